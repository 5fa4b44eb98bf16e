//! The job runner end to end over a real store: lifecycle with rising progress, cancellation,
//! failures, graceful hand-back on shutdown, reclaim after a dead worker, and two runners that
//! never run the same job. The numerical step is a scripted `JobWork` here so the timing of
//! each mechanism is controlled; `jobs_pipeline.rs` runs the real estimate/plan work.
use crate::store_support;

use crate::common::eventually::*;
use causalnav::jobs::*;
use causalnav::store::*;
use causalnav_core::estimate::Dataset;
use causalnav_core::{CancelFlag, PointError};
use std::cell::RefCell;
use std::ops::ControlFlow;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use store_support::*;
use uuid::Uuid;

/// Sleeps `steps` × `step`, reporting progress and checking the cancel flag each step.
struct ScriptedWork {
    steps: usize,
    step: Duration,
    fail_with: Option<String>,
    ran: Arc<Mutex<Vec<Uuid>>>,
}

impl ScriptedWork {
    fn new(steps: usize, step_ms: u64) -> Self {
        Self {
            steps,
            step: Duration::from_millis(step_ms),
            fail_with: None,
            ran: Arc::default(),
        }
    }
}

impl JobWork for ScriptedWork {
    fn run(
        &self,
        job: Uuid,
        spec: &JobSpec,
        data: Arc<Dataset>,
        _map: Option<Arc<causalnav_core::terrain::ElevationMap>>,
        progress: ProgressFn<'_>,
        cancel: &CancelFlag,
    ) -> Result<WorkOutput, WorkError> {
        for i in 0..self.steps {
            if cancel.is_cancelled() {
                return Err(WorkError::Cancelled);
            }
            progress("planning", i as f64 / self.steps as f64);
            std::thread::sleep(self.step);
        }
        if let Some(e) = &self.fail_with {
            return Err(WorkError::Failed(e.clone()));
        }
        self.ran.lock().unwrap().push(job);
        let blob = format!("policy of {job} over {} rows", data.len).into_bytes();
        match spec {
            JobSpec::Plan(_) => Ok(WorkOutput {
                result: serde_json::json!({"rows": data.len}),
                artifact: WorkArtifact::Policy {
                    blob,
                    settings: serde_json::json!({"steps": self.steps}),
                },
            }),
            JobSpec::Estimate(_) => Err(WorkError::Failed("scripted work only plans".into())),
        }
    }
}

fn config(lease_ms: u64) -> RunnerConfig {
    RunnerConfig {
        lease: Duration::from_millis(lease_ms),
        heartbeat: Duration::from_millis(lease_ms / 3),
        progress_interval: Duration::from_millis(20),
        poll_interval: Duration::from_millis(50),
        shutdown_grace: Duration::from_secs(5),
        ..RunnerConfig::default()
    }
}

async fn dataset_with_rows(store: &dyn Store, n: usize) -> Uuid {
    let schema = track_schema();
    let d = store.create_dataset("d", &schema).await.unwrap();
    let body = ndjson(&schema, &transitions(n, false));
    causalnav::ingest::ingest(
        store,
        d.id,
        Some("application/x-ndjson"),
        body_stream(body, 4096),
        None,
        u64::MAX,
    )
    .await
    .unwrap();
    d.id
}

fn plan_spec(dataset: Uuid, name: &str) -> JobSpec {
    JobSpec::from_json(&serde_json::json!({"kind": "plan", "dataset": dataset, "publish_as": name}))
        .unwrap()
}

/// Poll the job every 15 ms (the lifecycle test looks at the rows seen on the way) until
/// `done(job)`, for at most `secs`, failing with `what` it waited for; returns every observed
/// row.
async fn watch(
    store: &dyn Store,
    id: Uuid,
    what: &str,
    secs: u64,
    done: impl Fn(&JobRecord) -> bool,
) -> Vec<JobRecord> {
    let seen = RefCell::new(Vec::new());
    let (seen_ref, done) = (&seen, &done);
    eventually_every(
        format!("job {id} {what}"),
        Duration::from_secs(secs),
        Duration::from_millis(15),
        || async move {
            let j = store.get_job(id).await.unwrap();
            let stop = done(&j);
            let shown = format!("{j:?}");
            seen_ref.borrow_mut().push(j);
            if stop {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(shown)
            }
        },
    )
    .await;
    seen.into_inner()
}

fn finished(j: &JobRecord) -> bool {
    j.status.is_terminal()
}

async fn a_plan_job_runs_with_rising_progress_and_publishes(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 500).await;
    let work = Arc::new(ScriptedWork::new(40, 15));
    let runner = Runner::start(t.store.clone(), work.clone(), config(3000));
    let mut events = runner.events();
    let job = submit(
        t.store.as_ref(),
        &plan_spec(dataset, "track"),
        Some(&runner.waker()),
    )
    .await
    .unwrap();
    assert_eq!(job.status, JobStatus::Queued);
    let seen = watch(t.store.as_ref(), job.id, "to finish", 30, finished).await;
    let last = seen.last().unwrap();
    assert_eq!(last.status, JobStatus::Succeeded, "{:?}", last.error);
    assert!(seen.iter().any(|j| j.status == JobStatus::Running));
    let fractions: Vec<f64> = seen.iter().map(|j| j.progress).collect();
    assert!(
        fractions.windows(2).all(|w| w[0] <= w[1]),
        "progress fell: {fractions:?}"
    );
    assert!(
        fractions.iter().any(|&f| f > 0.0 && f < 1.0),
        "no intermediate progress: {fractions:?}"
    );
    assert_eq!(last.progress, 1.0);
    assert_eq!(
        last.artifact,
        Some(ArtifactRef::Policy {
            name: "track".into(),
            version: PolicyVersion::new(1)
        })
    );
    assert_eq!(last.result, Some(serde_json::json!({"rows": 500})));
    let blob = t
        .store
        .load_policy_blob("track", PolicyVersion::new(1))
        .await
        .unwrap();
    assert_eq!(
        blob,
        format!("policy of {} over 500 rows", job.id).into_bytes()
    );

    let mut got = Vec::new();
    while got.len() < 3 {
        got.push(
            tokio::time::timeout(Duration::from_secs(5), events.recv())
                .await
                .unwrap()
                .unwrap(),
        );
    }
    assert_eq!(
        got[0],
        JobEvent::Started {
            id: job.id,
            kind: JobKind::Plan
        }
    );
    assert!(
        matches!(got[1], JobEvent::Finished { id, status: JobStatus::Succeeded, .. } if id == job.id)
    );
    assert_eq!(
        got[2],
        JobEvent::Published {
            name: "track".into(),
            version: PolicyVersion::new(1)
        }
    );
    runner.shutdown().await;
}

async fn a_running_job_is_cancelled(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 100).await;
    let runner = Runner::start(
        t.store.clone(),
        Arc::new(ScriptedWork::new(2000, 10)),
        config(3000),
    );
    let job = submit(
        t.store.as_ref(),
        &plan_spec(dataset, "c"),
        Some(&runner.waker()),
    )
    .await
    .unwrap();
    watch(t.store.as_ref(), job.id, "to run with progress", 10, |j| {
        j.status == JobStatus::Running && j.progress > 0.0
    })
    .await;
    t.store.request_cancel(job.id).await.unwrap();
    let seen = watch(t.store.as_ref(), job.id, "to finish", 10, finished).await;
    let last = seen.last().unwrap();
    assert_eq!(last.status, JobStatus::Cancelled);
    assert!(last.progress < 1.0);
    assert!(t.store.list_policies().await.unwrap().is_empty());
    runner.shutdown().await;
}

async fn a_failing_job_reports_its_error(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 100).await;
    let mut work = ScriptedWork::new(3, 5);
    work.fail_with = Some("policy evaluation: singular system at iteration 2".into());
    let runner = Runner::start(t.store.clone(), Arc::new(work), config(3000));
    let job = submit(
        t.store.as_ref(),
        &plan_spec(dataset, "f"),
        Some(&runner.waker()),
    )
    .await
    .unwrap();
    let last = watch(t.store.as_ref(), job.id, "to finish", 10, finished)
        .await
        .pop()
        .unwrap();
    assert_eq!(last.status, JobStatus::Failed);
    assert_eq!(
        last.error.as_deref(),
        Some("policy evaluation: singular system at iteration 2")
    );
    // A job on a dataset without rows fails with a clear error too.
    let empty = t
        .store
        .create_dataset("empty", &track_schema())
        .await
        .unwrap();
    let job = submit(
        t.store.as_ref(),
        &plan_spec(empty.id, "f"),
        Some(&runner.waker()),
    )
    .await
    .unwrap();
    let last = watch(t.store.as_ref(), job.id, "to finish", 10, finished)
        .await
        .pop()
        .unwrap();
    assert_eq!(last.status, JobStatus::Failed);
    assert!(
        last.error
            .as_deref()
            .unwrap_or("")
            .contains("no transitions"),
        "{:?}",
        last.error
    );
    runner.shutdown().await;
}

async fn shutdown_hands_the_job_back_and_another_runner_finishes_it(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 100).await;
    let slow = Runner::start(
        t.store.clone(),
        Arc::new(ScriptedWork::new(5000, 10)),
        config(3000),
    );
    let job = submit(
        t.store.as_ref(),
        &plan_spec(dataset, "h"),
        Some(&slow.waker()),
    )
    .await
    .unwrap();
    watch(t.store.as_ref(), job.id, "to run with progress", 10, |j| {
        j.status == JobStatus::Running && j.progress > 0.0
    })
    .await;
    slow.shutdown().await;
    let back = t.store.get_job(job.id).await.unwrap();
    assert_eq!(
        (back.status, back.attempts, back.lease_owner.as_deref()),
        (JobStatus::Queued, 0, None)
    );

    let fast = Runner::start(
        t.reopen().await,
        Arc::new(ScriptedWork::new(2, 5)),
        config(3000),
    );
    let last = watch(t.store.as_ref(), job.id, "to finish", 10, finished)
        .await
        .pop()
        .unwrap();
    assert_eq!((last.status, last.attempts), (JobStatus::Succeeded, 1));
    fast.shutdown().await;
}

/// A worker that claimed the job and died (its lease simply expires): a runner started after
/// the lease ran out reclaims it and completes it.
async fn a_dead_workers_job_completes_after_its_lease_expires(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 100).await;
    let job = submit(t.store.as_ref(), &plan_spec(dataset, "r"), None)
        .await
        .unwrap();
    let dead = t
        .store
        .claim_job("killed-process", Duration::from_millis(300), 3)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(dead.id, job.id);
    t.clock.advance(Duration::from_millis(301));
    let runner = Runner::start(
        t.reopen().await,
        Arc::new(ScriptedWork::new(2, 5)),
        config(3000),
    );
    let last = watch(t.store.as_ref(), job.id, "to finish", 15, finished)
        .await
        .pop()
        .unwrap();
    assert_eq!((last.status, last.attempts), (JobStatus::Succeeded, 2));
    assert_eq!(
        t.store.get_policy("r", None).await.unwrap().job,
        Some(job.id)
    );
    runner.shutdown().await;
}

async fn two_runners_run_each_job_exactly_once(t: &TestStore) {
    let dataset = dataset_with_rows(t.store.as_ref(), 100).await;
    let ran: Arc<Mutex<Vec<Uuid>>> = Arc::default();
    let mut runners = Vec::new();
    for store in [t.store.clone(), t.reopen().await] {
        let mut work = ScriptedWork::new(3, 5);
        work.ran = ran.clone();
        runners.push(Runner::start(
            store,
            Arc::new(work),
            RunnerConfig {
                workers: 2,
                ..config(3000)
            },
        ));
    }
    let mut ids = Vec::new();
    for i in 0..12 {
        ids.push(
            submit(
                t.store.as_ref(),
                &plan_spec(dataset, &format!("p{}", i % 3)),
                None,
            )
            .await
            .unwrap()
            .id,
        );
    }
    for id in &ids {
        let last = watch(t.store.as_ref(), *id, "to finish", 30, finished)
            .await
            .pop()
            .unwrap();
        assert_eq!((last.status, last.attempts), (JobStatus::Succeeded, 1));
    }
    let mut ran = ran.lock().unwrap().clone();
    ran.sort();
    let mut want = ids.clone();
    want.sort();
    assert_eq!(ran, want, "some job ran twice or never");
    // Four versions per name, dense.
    for name in ["p0", "p1", "p2"] {
        assert_eq!(
            t.store.get_policy(name, None).await.unwrap().version,
            PolicyVersion::new(4)
        );
    }
    for r in runners {
        r.shutdown().await;
    }
}

async fn submit_validates_the_spec_against_the_dataset(t: &TestStore) {
    let d = t.store.create_dataset("d", &track_schema()).await.unwrap();
    let bad_name = plan_spec(d.id, "has space");
    assert!(matches!(
        submit(t.store.as_ref(), &bad_name, None).await,
        Err(SubmitError::Spec(SpecError::PolicyName { .. }))
    ));
    let bad_points = JobSpec::from_json(
        &serde_json::json!({"kind": "estimate", "dataset": d.id, "points": [[1.0, 2.0]]}),
    )
    .unwrap();
    assert!(matches!(
        submit(t.store.as_ref(), &bad_points, None).await,
        Err(SubmitError::Spec(SpecError::Points(PointError::Length {
            expected: 4,
            got: 2,
            ..
        })))
    ));
    let missing = plan_spec(Uuid::new_v4(), "x");
    assert!(matches!(
        submit(t.store.as_ref(), &missing, None).await,
        Err(SubmitError::Store(StoreError::NotFound {
            what: "dataset",
            ..
        }))
    ));
    assert!(t.store.list_jobs(None, 10).await.unwrap().is_empty());
}

store_suite!(
    a_plan_job_runs_with_rising_progress_and_publishes,
    a_running_job_is_cancelled,
    a_failing_job_reports_its_error,
    shutdown_hands_the_job_back_and_another_runner_finishes_it,
    a_dead_workers_job_completes_after_its_lease_expires,
    two_runners_run_each_job_exactly_once,
    submit_validates_the_spec_against_the_dataset,
);
