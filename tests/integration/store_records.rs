//! Datasets, policy versions, moment fields and job rows in the store, on SQLite and (with
//! TEST_DATABASE_URL) PostgreSQL.
use crate::store_support;

use causalnav::store::*;
use causalnav_core::estimate::{Diagnostics, MomentField, Overlap, ShiftFrame};
use std::collections::BTreeSet;
use std::sync::Arc;
use store_support::*;
use uuid::Uuid;

async fn datasets_are_listed_and_found(t: &TestStore) {
    let schema = track_schema();
    let a = t.store.create_dataset("first", &schema).await.unwrap();
    let b = t.store.create_dataset("second", &schema).await.unwrap();
    assert_eq!(a.rows, 0);
    assert_eq!(a.action_counts, vec![0; 4]);
    assert_eq!(a.bounds, Bounds::default());
    let listed: Vec<Uuid> = t
        .store
        .list_datasets()
        .await
        .unwrap()
        .iter()
        .map(|d| d.id)
        .collect();
    assert_eq!(listed.len(), 2);
    assert!(listed.contains(&a.id) && listed.contains(&b.id));
    let got = t.store.get_dataset(b.id).await.unwrap();
    assert_eq!((got.name.as_str(), &got.schema), ("second", &schema));
    let missing = Uuid::new_v4();
    assert!(matches!(
        t.store.get_dataset(missing).await,
        Err(StoreError::NotFound {
            what: "dataset",
            ..
        })
    ));
    assert!(t.store.load_dataset(a.id).await.unwrap().len == 0);
    t.store.ping().await.unwrap();
}

fn policy(name: &str, dataset: Uuid, tag: &str) -> NewPolicy {
    NewPolicy {
        name: name.into(),
        blob: tag.as_bytes().to_vec(),
        settings: serde_json::json!({ "tag": tag }),
        dataset,
        job: None,
    }
}

async fn policy_versions_are_immutable_and_the_name_moves(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    assert!(matches!(
        t.store.get_policy("track", None).await,
        Err(StoreError::NotFound { what: "policy", .. })
    ));
    for i in 1..=3u32 {
        let v = t
            .store
            .publish_policy(policy("track", d.id, &format!("v{i}")))
            .await
            .unwrap();
        assert_eq!((v.version, v.current), (PolicyVersion::new(i), true));
    }
    t.store
        .publish_policy(policy("other", d.id, "o1"))
        .await
        .unwrap();
    let current = t.store.get_policy("track", None).await.unwrap();
    let (v1, v3) = (PolicyVersion::new(1), PolicyVersion::new(3));
    assert_eq!(current.version, v3);
    assert_eq!(current.settings["tag"], "v3");
    let old = t.store.get_policy("track", Some(v1)).await.unwrap();
    assert!(!old.current);
    assert_eq!(t.store.load_policy_blob("track", v1).await.unwrap(), b"v1");
    assert_eq!(t.store.load_policy_blob("track", v3).await.unwrap(), b"v3");
    let versions: Vec<u32> = t
        .store
        .list_policy_versions("track")
        .await
        .unwrap()
        .iter()
        .map(|v| v.version.get())
        .collect();
    assert_eq!(versions, vec![1, 2, 3]);
    let names = t.store.current_versions().await.unwrap();
    assert_eq!(
        names,
        vec![("other".to_string(), v1), ("track".to_string(), v3)]
    );
    assert_eq!(t.store.list_policies().await.unwrap().len(), 2);
    assert!(matches!(
        t.store.get_policy("track", Some(PolicyVersion::new(9))).await,
        Err(StoreError::NotFound {
            what: "policy version",
            id,
        }) if id == "track@9"
    ));
}

/// Publishers on two connection pools race; versions come out dense, the pointer ends at the
/// last, and a reader polling meanwhile always finds the current version's blob.
async fn concurrent_publishes_are_atomic(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let second = t.reopen().await;
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let store = t.store.clone();
        let stop = stop.clone();
        tokio::spawn(async move {
            let mut seen = 0;
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                match store.get_policy("race", None).await {
                    Ok(v) => {
                        let blob = store.load_policy_blob("race", v.version).await.unwrap();
                        assert_eq!(
                            serde_json::json!({"tag": String::from_utf8(blob).unwrap()}),
                            v.settings
                        );
                        seen += 1;
                    }
                    Err(StoreError::NotFound { .. }) => {}
                    Err(e) => panic!("reader failed: {e}"),
                }
                tokio::task::yield_now().await;
            }
            seen
        })
    };
    let mut tasks = Vec::new();
    for p in 0..4 {
        let store: Arc<dyn Store> = if p % 2 == 0 {
            t.store.clone()
        } else {
            second.clone()
        };
        tasks.push(tokio::spawn(async move {
            for i in 0..5 {
                store
                    .publish_policy(policy("race", d.id, &format!("p{p}-{i}")))
                    .await
                    .unwrap();
            }
        }));
    }
    for task in tasks {
        task.await.unwrap();
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    assert!(reader.await.unwrap() > 0);
    let versions: BTreeSet<u32> = t
        .store
        .list_policy_versions("race")
        .await
        .unwrap()
        .iter()
        .map(|v| v.version.get())
        .collect();
    assert_eq!(versions, (1..=20).collect());
    assert_eq!(
        t.store.get_policy("race", None).await.unwrap().version,
        PolicyVersion::new(20)
    );
}

async fn moment_fields_round_trip(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let mut field = MomentField::new(2, 4, 3, ShiftFrame::Body);
    for (i, m) in field.mu.iter_mut().enumerate() {
        *m = i as f64 * 0.5;
    }
    for (i, s) in field.sigma.iter_mut().enumerate() {
        *s = i as f64 * 0.25;
    }
    for (i, dg) in field.diagnostics.iter_mut().enumerate() {
        *dg = Diagnostics {
            n_a: i as u32,
            ess: 1.5,
            e_min: 0.1,
            e_max: 0.9,
            n_clipped: 1,
            weight_ratio: 1.0,
            radius: 2.0,
            psd_projected: i % 2 == 0,
            unknown: false,
            defined: true,
            overlap: Overlap::classify(i as u32, 1.5),
            fallback: i == 0,
        };
    }
    // Finite, so that `==` compares them (NaN entries round-trip bit for bit too: the store's
    // own blob tests).
    for (i, se) in field.mu_se.iter_mut().enumerate() {
        *se = i as f64 * 0.01;
    }
    let points = vec![0.0, 1.0, 0.5, 0.9, 2.0, 3.0, -0.5, 0.1];
    let id = t
        .store
        .put_moment_field(NewMomentField {
            dataset: d.id,
            job: None,
            points: points.clone(),
            settings: serde_json::json!({"estimator": "dr"}),
            field: field.clone(),
        })
        .await
        .unwrap();
    let got = t.store.get_moment_field(id).await.unwrap();
    assert_eq!((got.field, got.points, got.dataset), (field, points, d.id));
    assert!(matches!(
        t.store.get_moment_field(Uuid::new_v4()).await,
        Err(StoreError::NotFound {
            what: "moment field",
            ..
        })
    ));
}

async fn job_rows_enqueue_list_and_cancel(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let new = |n: u32| NewJob {
        kind: JobKind::Plan,
        dataset: d.id,
        spec: serde_json::json!({"kind": "plan", "n": n}),
    };
    let a = t.store.enqueue_job(new(1)).await.unwrap();
    let b = t.store.enqueue_job(new(2)).await.unwrap();
    assert_eq!(
        (a.status, a.progress, a.attempts),
        (JobStatus::Queued, 0.0, 0)
    );
    assert_eq!(a.spec["n"], 1);
    assert_eq!(t.store.get_job(b.id).await.unwrap(), b);
    assert_eq!(t.store.list_jobs(None, 10).await.unwrap().len(), 2);
    assert_eq!(t.store.list_jobs(None, 1).await.unwrap().len(), 1);
    assert_eq!(
        t.store.queue_depth().await.unwrap(),
        QueueDepth {
            queued: 2,
            running: 0
        }
    );

    let cancelled = t.store.request_cancel(a.id).await.unwrap();
    assert_eq!(cancelled.status, JobStatus::Cancelled);
    assert!(cancelled.finished_ms.is_some());
    // Cancelling a finished job changes nothing.
    assert_eq!(t.store.request_cancel(a.id).await.unwrap(), cancelled);
    let queued = t
        .store
        .list_jobs(Some(JobStatus::Queued), 10)
        .await
        .unwrap();
    assert_eq!(queued.iter().map(|j| j.id).collect::<Vec<_>>(), vec![b.id]);
    assert!(matches!(
        t.store.request_cancel(Uuid::new_v4()).await,
        Err(StoreError::NotFound { what: "job", .. })
    ));
}

store_suite!(
    datasets_are_listed_and_found,
    policy_versions_are_immutable_and_the_name_moves,
    concurrent_publishes_are_atomic,
    moment_fields_round_trip,
    job_rows_enqueue_list_and_cancel,
);
