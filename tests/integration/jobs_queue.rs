//! Leases in the store (docs/design.md §5.4): expiry and reclaim, exactly-once claiming under
//! concurrent claimers, hand-back, progress and cancellation flags, and publication that only
//! the lease holder can make. SQLite and (with TEST_DATABASE_URL) PostgreSQL. Leases expire by
//! advancing the test's clock, never by sleeping.
use crate::store_support;

use causalnav::store::*;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use store_support::*;
use uuid::Uuid;

async fn enqueue(store: &dyn Store, dataset: Uuid) -> JobRecord {
    store
        .enqueue_job(NewJob {
            kind: JobKind::Plan,
            dataset,
            spec: serde_json::json!({"kind": "plan"}),
        })
        .await
        .unwrap()
}

fn publish(dataset: Uuid, job: Uuid, tag: &str) -> JobOutcome {
    JobOutcome::Succeeded {
        result: serde_json::json!({"by": tag}),
        artifact: Some(NewArtifact::Policy(NewPolicy {
            name: "p".into(),
            blob: tag.as_bytes().to_vec(),
            settings: serde_json::json!({}),
            dataset,
            job: Some(job),
        })),
    }
}

const SHORT: Duration = Duration::from_millis(200);
const LONG: Duration = Duration::from_secs(60);

async fn an_expired_lease_is_reclaimed_and_the_old_owner_cannot_publish(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let job = enqueue(t.store.as_ref(), d.id).await;
    let a = t.store.claim_job("a", SHORT, 5).await.unwrap().unwrap();
    assert_eq!(
        (a.id, a.status, a.attempts),
        (job.id, JobStatus::Running, 1)
    );
    assert_eq!(a.lease_owner.as_deref(), Some("a"));
    assert!(a.started_ms.is_some());
    // A live lease excludes other claimers.
    assert!(t.store.claim_job("b", LONG, 5).await.unwrap().is_none());
    t.clock.advance(SHORT * 2);
    let b = t.store.claim_job("b", LONG, 5).await.unwrap().unwrap();
    assert_eq!((b.id, b.attempts), (job.id, 2));
    assert_eq!(b.lease_owner.as_deref(), Some("b"));
    assert_eq!(b.started_ms, a.started_ms);

    assert!(matches!(
        t.store.renew_lease(job.id, "a", LONG, None).await,
        Err(StoreError::LeaseLost { .. })
    ));
    assert!(matches!(
        t.store
            .finish_job(job.id, "a", publish(d.id, job.id, "a"))
            .await,
        Err(StoreError::LeaseLost { .. })
    ));
    assert!(
        t.store.list_policies().await.unwrap().is_empty(),
        "a lost lease published"
    );

    let done = t
        .store
        .finish_job(job.id, "b", publish(d.id, job.id, "b"))
        .await
        .unwrap();
    assert_eq!((done.status, done.progress), (JobStatus::Succeeded, 1.0));
    assert_eq!(
        done.artifact,
        Some(ArtifactRef::Policy {
            name: "p".into(),
            version: PolicyVersion::new(1)
        })
    );
    assert_eq!(done.result, Some(serde_json::json!({"by": "b"})));
    assert_eq!(done.lease_owner, None);
    let v = t.store.get_policy("p", None).await.unwrap();
    assert_eq!((v.version, v.job), (PolicyVersion::new(1), Some(job.id)));
    assert_eq!(
        t.store.load_policy_blob("p", v.version).await.unwrap(),
        b"b"
    );
    // A finished job is never claimed again, however old its lease.
    assert!(t.store.claim_job("c", LONG, 5).await.unwrap().is_none());
}

/// A lease runs from the claim by the store's clock and holds through its last millisecond.
async fn a_lease_ends_exactly_when_its_time_is_up(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let job = enqueue(t.store.as_ref(), d.id).await;
    let claimed_at = t.clock.now_ms();
    let a = t.store.claim_job("a", SHORT, 5).await.unwrap().unwrap();
    assert_eq!(a.started_ms, Some(claimed_at));
    assert_eq!(
        a.lease_expires_ms,
        Some(claimed_at + SHORT.as_millis() as i64)
    );
    t.clock.advance(SHORT);
    assert!(t.store.claim_job("b", LONG, 5).await.unwrap().is_none());
    t.clock.advance(Duration::from_millis(1));
    let b = t.store.claim_job("b", LONG, 5).await.unwrap().unwrap();
    let reclaimed_at = claimed_at + SHORT.as_millis() as i64 + 1;
    assert_eq!((b.id, b.attempts, b.updated_ms), (job.id, 2, reclaimed_at));
}

async fn a_job_whose_workers_keep_dying_fails_after_max_attempts(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let job = enqueue(t.store.as_ref(), d.id).await;
    for owner in ["a", "b"] {
        assert!(t
            .store
            .claim_job(owner, Duration::from_millis(50), 2)
            .await
            .unwrap()
            .is_some());
        t.clock.advance(Duration::from_millis(120));
    }
    assert!(t.store.claim_job("c", LONG, 2).await.unwrap().is_none());
    let failed = t.store.get_job(job.id).await.unwrap();
    assert_eq!(failed.status, JobStatus::Failed);
    assert!(
        failed
            .error
            .as_deref()
            .unwrap_or("")
            .contains("expired 2 times"),
        "{:?}",
        failed.error
    );
}

/// Six claimers on two pools drain 30 jobs; every job is claimed exactly once.
async fn concurrent_claimers_take_each_job_exactly_once(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let mut all = Vec::new();
    for _ in 0..30 {
        all.push(enqueue(t.store.as_ref(), d.id).await.id);
    }
    let second = t.reopen().await;
    let claims: Arc<Mutex<HashMap<Uuid, Vec<String>>>> = Arc::default();
    let mut tasks = Vec::new();
    for w in 0..6 {
        let store: Arc<dyn Store> = if w % 2 == 0 {
            t.store.clone()
        } else {
            second.clone()
        };
        let claims = claims.clone();
        tasks.push(tokio::spawn(async move {
            let owner = format!("w{w}");
            while let Some(job) = store.claim_job(&owner, LONG, 3).await.unwrap() {
                claims
                    .lock()
                    .unwrap()
                    .entry(job.id)
                    .or_default()
                    .push(owner.clone());
                let out = JobOutcome::Succeeded {
                    result: serde_json::json!({}),
                    artifact: None,
                };
                store.finish_job(job.id, &owner, out).await.unwrap();
            }
        }));
    }
    for task in tasks {
        task.await.unwrap();
    }
    // Every task has ended: take the map out so no lock is held across the awaits below.
    let claims = std::mem::take(&mut *claims.lock().unwrap());
    assert_eq!(claims.len(), 30);
    for id in &all {
        assert_eq!(claims[id].len(), 1, "job {id} claimed by {:?}", claims[id]);
        let j = t.store.get_job(*id).await.unwrap();
        assert_eq!((j.status, j.attempts), (JobStatus::Succeeded, 1));
    }
}

async fn hand_back_requeues_without_counting_an_attempt(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let job = enqueue(t.store.as_ref(), d.id).await;
    t.store.claim_job("a", LONG, 3).await.unwrap().unwrap();
    assert!(matches!(
        t.store.hand_back(job.id, "b").await,
        Err(StoreError::LeaseLost { .. })
    ));
    t.store.hand_back(job.id, "a").await.unwrap();
    let j = t.store.get_job(job.id).await.unwrap();
    assert_eq!(
        (j.status, j.attempts, j.lease_owner, j.lease_expires_ms),
        (JobStatus::Queued, 0, None, None)
    );
    let again = t.store.claim_job("b", LONG, 3).await.unwrap().unwrap();
    assert_eq!((again.id, again.attempts), (job.id, 1));
}

async fn renewals_write_progress_and_report_cancellation(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let job = enqueue(t.store.as_ref(), d.id).await;
    let claimed = t.store.claim_job("a", SHORT, 3).await.unwrap().unwrap();
    let p = Progress {
        stage: "estimating".into(),
        fraction: 0.4,
    };
    let state = t
        .store
        .renew_lease(job.id, "a", LONG, Some(&p))
        .await
        .unwrap();
    assert!(!state.cancel_requested);
    let j = t.store.get_job(job.id).await.unwrap();
    assert_eq!((j.stage.as_str(), j.progress), ("estimating", 0.4));
    assert!(j.lease_expires_ms.unwrap() > claimed.lease_expires_ms.unwrap());
    // The renewed lease outlives the original short one.
    t.clock.advance(SHORT * 2);
    assert!(t.store.claim_job("b", LONG, 3).await.unwrap().is_none());

    let c = t.store.request_cancel(job.id).await.unwrap();
    assert_eq!((c.status, c.cancel_requested), (JobStatus::Running, true));
    assert!(
        t.store
            .renew_lease(job.id, "a", LONG, None)
            .await
            .unwrap()
            .cancel_requested
    );
    let done = t
        .store
        .finish_job(job.id, "a", JobOutcome::Cancelled)
        .await
        .unwrap();
    assert_eq!((done.status, done.progress), (JobStatus::Cancelled, 0.4));
    assert_eq!(t.store.queue_depth().await.unwrap(), QueueDepth::default());
}

store_suite!(
    an_expired_lease_is_reclaimed_and_the_old_owner_cannot_publish,
    a_lease_ends_exactly_when_its_time_is_up,
    a_job_whose_workers_keep_dying_fails_after_max_attempts,
    concurrent_claimers_take_each_job_exactly_once,
    hand_back_requeues_without_counting_an_attempt,
    renewals_write_progress_and_report_cancellation,
);
