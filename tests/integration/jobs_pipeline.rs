//! Jobs running the REAL estimate/plan work (`PipelineWork`) on a small synthetic dataset
//! uploaded through the streaming ingest: the published policy and the stored moment field equal
//! what the pipeline computes in-process on the same data and settings, and progress rises
//! through the estimating and planning stages. SQLite and (with TEST_DATABASE_URL) PostgreSQL.
use crate::store_support;

use crate::common::eventually::*;
use causalnav::ingest::ingest;
use causalnav::jobs::*;
use causalnav::store::*;
use causalnav_core::estimate::synthetic::{Logging, SyntheticSpec};
use causalnav_core::estimate::{Dataset, Transition};
use causalnav_core::pipeline::{learn_and_plan, support_field, Stage};
use causalnav_core::plan::Policy;
use causalnav_core::{CancelFlag, QueryPoints};
use std::cell::RefCell;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::Duration;
use store_support::*;
use uuid::Uuid;

/// 2000 confounded transitions, 2 speeds × 3 turn rates, fixed seed.
fn synthetic() -> Dataset {
    SyntheticSpec {
        transitions: 2000,
        speeds: vec![0.5, 1.5],
        turn_rates: vec![-0.5, 0.0, 0.5],
        logging: Logging::Confounded { strength: 3.0 },
        noise: 0.05,
        extent: 10.0,
        dt: 0.5,
        seed: 7,
    }
    .generate()
    .unwrap()
    .dataset
}

/// Field by field, so that a failure names the column instead of printing both datasets.
fn assert_same_dataset(got: &Dataset, want: &Dataset) {
    assert_eq!(got.schema, want.schema, "schema");
    assert_eq!(got.len, want.len, "len");
    assert_eq!(got.episode, want.episode, "episode");
    assert_eq!(got.t, want.t, "t");
    // Bitwise: the upload must not lose a single ulp of any value.
    let columns = [
        ("state", &got.state, &want.state),
        ("feature", &got.feature, &want.feature),
        ("next_state", &got.next_state, &want.next_state),
    ];
    for (name, g, w) in columns {
        assert_eq!(g.len(), w.len(), "{name}: length");
        if let Some(i) = (0..g.len()).find(|&i| g[i].to_bits() != w[i].to_bits()) {
            panic!("{name}[{i}]: stored {} but uploaded {}", g[i], w[i]);
        }
    }
    assert_eq!(got.action, want.action, "action");
    assert!(got.propensity == want.propensity, "propensity");
    assert!(got.reward == want.reward, "reward");
}

fn rows_of(d: &Dataset) -> Vec<Transition> {
    (0..d.len).map(|i| d.transition(i)).collect()
}

/// Upload the synthetic data as NDJSON (with propensity and reward) and return its id.
async fn upload_synthetic(store: &dyn Store, data: &Dataset) -> Uuid {
    let info = store
        .create_dataset("synthetic", &data.schema)
        .await
        .unwrap();
    let mut body = String::new();
    for t in rows_of(data) {
        body.push_str(&serde_json::to_string(&t).unwrap());
        body.push('\n');
    }
    let report = ingest(
        store,
        info.id,
        Some("application/x-ndjson"),
        body_stream(body, 8192),
        None,
        u64::MAX,
    )
    .await
    .unwrap();
    assert_eq!(report.total, data.len as u64);
    info.id
}

/// Poll the job every 10 ms (the test looks for the stages seen on the way) until it finishes;
/// returns the last row and every observed row.
async fn finish(store: &dyn Store, id: Uuid) -> (JobRecord, Vec<JobRecord>) {
    let seen = RefCell::new(Vec::new());
    let seen_ref = &seen;
    let done = eventually_every(
        format!("job {id} to finish"),
        Duration::from_secs(120),
        Duration::from_millis(10),
        || async move {
            let j = store.get_job(id).await.unwrap();
            seen_ref.borrow_mut().push(j.clone());
            if j.status.is_terminal() {
                ControlFlow::Break(j)
            } else {
                ControlFlow::Continue(format!("{j:?}"))
            }
        },
    )
    .await;
    (done, seen.into_inner())
}

fn runner(store: Arc<dyn Store>) -> RunnerHandle {
    let config = RunnerConfig {
        progress_interval: Duration::from_millis(5),
        poll_interval: Duration::from_millis(20),
        ..RunnerConfig::with_lease(Duration::from_secs(30))
    };
    Runner::start(store, PipelineWork::shared(), config)
}

async fn a_plan_job_publishes_the_policy_the_pipeline_computes(t: &TestStore) {
    let data = synthetic();
    let dataset = upload_synthetic(t.store.as_ref(), &data).await;
    let spec = JobSpec::from_json(&serde_json::json!({
        "kind": "plan", "dataset": dataset, "publish_as": "synthetic",
        "estimator": {"estimator": "dr", "k": 32, "k_reg": 8},
        "planner": {"support": {"n": 216}, "max_iterations": 6},
    }))
    .unwrap();
    let handle = runner(t.store.clone());
    let job = submit(t.store.as_ref(), &spec, Some(&handle.waker()))
        .await
        .unwrap();
    let (done, seen) = finish(t.store.as_ref(), job.id).await;
    assert_eq!(done.status, JobStatus::Succeeded, "{:?}", done.error);
    let fractions: Vec<f64> = seen.iter().map(|j| j.progress).collect();
    assert!(
        fractions.windows(2).all(|w| w[0] <= w[1]),
        "progress fell: {fractions:?}"
    );
    assert!(
        seen.iter()
            .any(|j| j.stage == "estimating" || j.stage == "planning"),
        "no stage seen"
    );
    let result = done.result.clone().unwrap();
    assert!(result["iterations"].as_u64().unwrap() >= 1);
    assert_eq!(result["transitions"], 2000);
    assert_eq!(
        done.artifact,
        Some(ArtifactRef::Policy {
            name: "synthetic".into(),
            version: PolicyVersion::new(1)
        })
    );

    // The same computation in-process, on the dataset as the store returns it.
    let JobSpec::Plan(p) = &spec else {
        unreachable!()
    };
    let loaded = Arc::new(t.store.load_dataset(dataset).await.unwrap());
    assert_same_dataset(&loaded, &data);
    let expected = learn_and_plan(
        loaded,
        &p.estimator,
        &p.planner,
        &p.feature,
        None,
        &|_: Stage, _| {},
        CancelFlag::never(),
    )
    .unwrap();
    let stored = Policy::from_bytes(
        &t.store
            .load_policy_blob("synthetic", PolicyVersion::new(1))
            .await
            .unwrap(),
    )
    .unwrap();
    assert_eq!(stored.to_bytes(), expected.policy.to_bytes());
    for i in (0..data.len).step_by(97) {
        let (s, c) = (data.state_row(i), data.feature_row(i));
        let got = stored.action(s, c).unwrap();
        let want = expected.policy.action(s, c).unwrap();
        assert_eq!(
            (got.action, got.value.to_bits()),
            (want.action, want.value.to_bits())
        );
    }
    let info = t.store.get_policy("synthetic", None).await.unwrap();
    assert_eq!(info.settings["planner"]["support"]["n"], 216);
    assert_eq!(info.job, Some(job.id));
    handle.shutdown().await;
}

async fn an_estimate_job_stores_the_pipeline_moment_field(t: &TestStore) {
    let data = synthetic();
    let dataset = upload_synthetic(t.store.as_ref(), &data).await;
    let points = vec![
        vec![5.0, 5.0, 0.0, 0.5],
        vec![2.0, 8.0, 1.0, 0.2],
        vec![9.0, 1.0, -2.0, 0.8],
    ];
    let at_points = JobSpec::from_json(&serde_json::json!({
        "kind": "estimate", "dataset": dataset, "estimator": {"estimator": "ipw", "k": 32},
        "points": points,
    }))
    .unwrap();
    let at_support = JobSpec::from_json(&serde_json::json!({
        "kind": "estimate", "dataset": dataset, "planner": {"support": {"n": 64}},
    }))
    .unwrap();
    let handle = runner(t.store.clone());
    let loaded = Arc::new(t.store.load_dataset(dataset).await.unwrap());
    for spec in [at_points, at_support] {
        let job = submit(t.store.as_ref(), &spec, Some(&handle.waker()))
            .await
            .unwrap();
        let (done, _) = finish(t.store.as_ref(), job.id).await;
        assert_eq!(done.status, JobStatus::Succeeded, "{:?}", done.error);
        let Some(ArtifactRef::MomentField { id }) = done.artifact else {
            panic!("no moment field: {done:?}");
        };
        let stored = t.store.get_moment_field(id).await.unwrap();
        let JobSpec::Estimate(e) = &spec else {
            unreachable!()
        };
        let expected = match &e.points {
            Some(rows) => {
                let valid = e.estimator.validate(&data.schema).unwrap();
                let est =
                    causalnav_core::estimate::MomentEstimator::new(loaded.clone(), valid).unwrap();
                let points = QueryPoints::from_rows(
                    rows,
                    data.schema.state_dim(),
                    data.schema.feature_dim(),
                )
                .unwrap();
                assert_eq!(stored.points, points.as_flat());
                est.field(&points).unwrap()
            }
            None => {
                support_field(
                    loaded.clone(),
                    &e.estimator,
                    &e.planner,
                    &e.feature,
                    &|_: Stage, _| {},
                    CancelFlag::never(),
                )
                .unwrap()
                .moments
            }
        };
        assert_eq!(stored.field.points, expected.points);
        // Bitwise equal, NaN (undefined) entries included.
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&stored.field.mu), bits(&expected.mu));
        assert_eq!(bits(&stored.field.sigma), bits(&expected.sigma));
        let result = done.result.unwrap();
        assert_eq!(result["points"], expected.points);
        // The overlap summary is the one of the field it reports on.
        assert_eq!(
            result["overlap"],
            serde_json::to_value(expected.overlap()).unwrap()
        );
    }
    handle.shutdown().await;
}

async fn invalid_settings_are_rejected_at_submit(t: &TestStore) {
    let data = synthetic();
    let dataset = upload_synthetic(t.store.as_ref(), &data).await;
    let zero_k = JobSpec::from_json(&serde_json::json!({
        "kind": "plan", "dataset": dataset, "publish_as": "x", "estimator": {"k": 0},
    }))
    .unwrap();
    assert!(matches!(
        submit(t.store.as_ref(), &zero_k, None).await,
        Err(SubmitError::Spec(SpecError::Estimator(_)))
    ));
    let bad_gamma = JobSpec::from_json(&serde_json::json!({
        "kind": "plan", "dataset": dataset, "publish_as": "x", "planner": {"gamma": 1.5},
    }))
    .unwrap();
    assert!(matches!(
        submit(t.store.as_ref(), &bad_gamma, None).await,
        Err(SubmitError::Spec(SpecError::Planner(_)))
    ));
}

store_suite!(
    a_plan_job_publishes_the_policy_the_pipeline_computes,
    an_estimate_job_stores_the_pipeline_moment_field,
    invalid_settings_are_rejected_at_submit,
);
