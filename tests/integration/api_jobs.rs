//! The job lifecycle over REST (docs/design.md §5.1, §5.4): queued → running → succeeded with rising
//! progress and a published policy; cancellation; a failure with a clear error.
use crate::common;

use std::time::Duration;

use common::*;
use reqwest::StatusCode;
use serde_json::json;

const ORDER: [&str; 3] = ["queued", "running", "succeeded"];

#[tokio::test]
async fn lifecycle_queued_running_succeeded_with_rising_progress() {
    // A server with no workers holds the job in `queued`; a second server on the same file then
    // runs it, so every state is observed deterministically.
    let front = TestApp::start_with(|c| c.workers = 0).await;
    let dataset = front.dataset_with(400, 21).await;
    let job = front
        .submit(&plan_spec(&dataset, "life", 400, "-(x*x + y*y)"))
        .await;
    let (s, body) = front.get(&format!("/v1/jobs/{job}")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(body["status"], "queued");
    assert_eq!(body["progress"], 0.0);
    let (_, list) = front.get("/v1/jobs?status=queued").await;
    assert_eq!(list.as_array().unwrap().len(), 1);

    let dir = front.stop().await;
    let config = config_in(dir.path());
    let worker = TestApp::start_in(dir, config).await;
    let seen = worker.wait_job(&job, Duration::from_secs(300)).await;
    let statuses: Vec<&str> = seen.iter().map(|b| b["status"].as_str().unwrap()).collect();
    let mut rank = 0;
    for s in &statuses {
        let r = ORDER
            .iter()
            .position(|o| o == s)
            .expect("a lifecycle status");
        assert!(r >= rank, "status went back: {statuses:?}");
        rank = r;
    }
    assert_eq!(*statuses.last().unwrap(), "succeeded");
    let progress: Vec<f64> = seen
        .iter()
        .map(|b| b["progress"].as_f64().unwrap())
        .collect();
    assert!(
        progress.windows(2).all(|w| w[1] >= w[0]),
        "progress fell: {progress:?}"
    );
    let last = seen.last().unwrap();
    assert_eq!(last["progress"], 1.0);
    assert!(last["started_at"].is_string() && last["finished_at"].is_string());
    assert_eq!(last["artifact"]["name"], "life");
    assert_eq!(last["artifact"]["version"], 1);
    // The chain is the default evaluation, and the job says how policy iteration ended.
    assert_eq!(last["result"]["evaluation"], "chain");
    // Overlap per action over the supporting states: one entry per action, shares in [0, 1].
    let overlap = last["result"]["overlap"].as_array().unwrap();
    assert_eq!(overlap.len(), 3, "{overlap:?}");
    for (a, o) in overlap.iter().enumerate() {
        assert_eq!(o["action"], a);
        assert!(o["pairs"].as_u64().unwrap() > 0);
        for share in ["no_neighbours", "low_ess", "clipped"] {
            let v = o[share].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{share} = {v}");
        }
    }
    let converged = last["result"]["converged"].as_bool().unwrap();
    assert_eq!(converged, last["result"]["termination"] == "policy_stable");
    assert_eq!(last["detail"], last["result"]["detail"]);
    assert!(
        last["result"]["chain"]["nonzeros_per_row"]
            .as_f64()
            .unwrap()
            > 1.0
    );
    // The published policy is listed with its settings.
    let (s, pol) = worker.get("/v1/policies/life").await;
    assert_eq!(s, StatusCode::OK, "{pol}");
    assert_eq!(pol["current"]["version"], 1);
    assert_eq!(pol["current"]["job"], job.as_str());
    worker.finish().await;
}

#[tokio::test]
async fn cancel_a_queued_and_a_running_job() {
    let front = TestApp::start_with(|c| c.workers = 0).await;
    let dataset = front.dataset_with(400, 22).await;
    let queued = front
        .submit(&plan_spec(&dataset, "never", 64, "-(x*x)"))
        .await;
    let (s, body) = front
        .post(&format!("/v1/jobs/{queued}/cancel"), &json!({}))
        .await;
    assert_eq!(s, StatusCode::OK, "{body}");
    assert_eq!(body["status"], "cancelled");
    // A big job, cancelled once it runs: the dense collocation at 3600 states takes seconds
    // (a chain plan of that size can finish before the cancel lands).
    let mut big = plan_spec(&dataset, "big", 3600, "-(x*x + y*y)");
    big["planner"]["evaluation"] = json!("collocation");
    let running = front.submit(&big).await;
    let dir = front.stop().await;
    let config = config_in(dir.path());
    let app = TestApp::start_in(dir, config).await;
    app.wait_running(&running, Duration::from_secs(120)).await;
    let (s, b) = app
        .post(&format!("/v1/jobs/{running}/cancel"), &json!({}))
        .await;
    assert_eq!(s, StatusCode::OK, "{b}");
    assert_eq!(b["cancel_requested"], true);
    let seen = app.wait_job(&running, Duration::from_secs(300)).await;
    assert_eq!(seen.last().unwrap()["status"], "cancelled");
    // Nothing was published by either job.
    let (s, _) = app.get("/v1/policies/big").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    // The cancelled queued job never ran.
    let (_, b) = app.get(&format!("/v1/jobs/{queued}")).await;
    assert_eq!(b["status"], "cancelled");
    assert_eq!(b["attempts"], 0);
    app.finish().await;
}

#[tokio::test]
async fn a_plan_that_did_not_converge_says_so() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 24).await;
    let mut spec = plan_spec(&dataset, "capped", 400, "-(x*x + y*y)");
    spec["planner"]["max_iterations"] = json!(1);
    let job = app.submit(&spec).await;
    let seen = app.wait_job(&job, Duration::from_secs(300)).await;
    let last = seen.last().unwrap();
    // The policy is still published (it is the greedy one under the last evaluation), but the
    // job does not claim convergence.
    assert_eq!(last["status"], "succeeded", "{last}");
    assert_eq!(last["result"]["termination"], "max_iterations", "{last}");
    assert_eq!(last["result"]["converged"], false);
    let detail = last["detail"].as_str().unwrap();
    assert!(detail.contains("did not converge"), "{detail}");
    app.finish().await;
}

#[tokio::test]
async fn a_failing_job_reports_a_clear_error() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(200, 23).await;
    // The reward compiles, but is NaN wherever x < 0: a run-time planner error that names the
    // first supporting state and action where it failed (a misspelt name is a 400 instead, see
    // `invalid_job_specs_are_400_before_enqueueing`).
    let job = app
        .submit(&plan_spec(&dataset, "broken", 64, "-(x*x) + math::ln(x)"))
        .await;
    let seen = app.wait_job(&job, Duration::from_secs(120)).await;
    let last = seen.last().unwrap();
    assert_eq!(last["status"], "failed", "{last}");
    let error = last["error"].as_str().unwrap();
    assert!(
        error.contains("evaluated to NaN"),
        "error does not say what went wrong: {error}"
    );
    let (s, _) = app.get("/v1/policies/broken").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    app.finish().await;
}

#[tokio::test]
async fn invalid_job_specs_are_400_before_enqueueing() {
    let app = TestApp::start().await;
    let dataset = app.create_dataset().await;
    let cases = [
        (
            json!({"kind": "plan", "dataset": dataset, "publish_as": "a@b"}),
            "publish_as",
        ),
        (json!({"kind": "plan", "dataset": dataset}), "body"),
        (json!({"kind": "fly", "dataset": dataset}), "body"),
        (
            json!({"kind": "plan", "dataset": dataset, "publish_as": "p", "feature": {"kind": "constant", "value": [1.0, 2.0]}}),
            "feature",
        ),
        // A reward naming a variable the dataset does not have, or one that does not parse,
        // is refused at submission, not when the job runs.
        (
            plan_spec(&dataset, "p", 64, "-(x*x + z*z)"),
            "planner.reward",
        ),
        (plan_spec(&dataset, "p", 64, "-(x*x +"), "planner.reward"),
    ];
    for (spec, field) in cases {
        let (s, b) = app.post("/v1/jobs", &spec).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{spec}: {b}");
        assert_eq!(b["error"]["field"], field, "{spec}: {b}");
        if field == "planner.reward" && spec["planner"]["reward"]["expr"] == "-(x*x + z*z)" {
            let reason = b["error"]["reason"].as_str().unwrap();
            assert!(reason.contains("unknown variable `z`"), "{reason}");
        }
    }
    let (s, _) = app
        .post(
            "/v1/jobs",
            &json!({"kind": "plan", "dataset": "00000000-0000-0000-0000-000000000000", "publish_as": "p"}),
        )
        .await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (_, list) = app.get("/v1/jobs").await;
    assert_eq!(list.as_array().unwrap().len(), 0);
    app.finish().await;

    // The server's cap on supporting states: `n`, or the product of `shape`, and at submission.
    let app = TestApp::start_with(|c| c.max_support_states = 100).await;
    let dataset = app.create_dataset().await;
    let mut shaped = plan_spec(&dataset, "p", 64, "-(x*x)");
    shaped["planner"]["support"] = json!({"layout": "grid", "shape": [11, 10]});
    for spec in [plan_spec(&dataset, "p", 101, "-(x*x)"), shaped] {
        let (s, b) = app.post("/v1/jobs", &spec).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{spec}: {b}");
        assert_eq!(b["error"]["field"], "planner.support", "{b}");
        let reason = b["error"]["reason"].as_str().unwrap();
        assert!(reason.contains("at most 100"), "{reason}");
    }
    let (s, b) = app
        .post("/v1/jobs", &plan_spec(&dataset, "p", 100, "-(x*x)"))
        .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{b}");
    app.wait_job(b["id"].as_str().unwrap(), Duration::from_secs(120))
        .await;
    app.finish().await;
}

#[tokio::test]
async fn queries_beyond_the_limit_are_400_and_states_without_an_answer_422() {
    // The reward is finite on the support (|x| ≤ 2) and overflows far from it.
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 23).await;
    let job = app
        .submit(&plan_spec(
            &dataset,
            "edge",
            256,
            "-(x*x + y*y) - math::exp(x) * 1e-300",
        ))
        .await;
    let seen = app.wait_job(&job, Duration::from_secs(300)).await;
    assert_eq!(seen.last().unwrap()["status"], "succeeded");
    let app_ref = &app;
    let ask = move |state: [f64; 2]| async move {
        let query = json!({"state": state, "feature": [0.5]});
        app_ref
            .token(Some(ROBOT))
            .post("/v1/policies/edge/action", &query)
            .await
    };
    let (s, b) = ask([0.1, 0.2]).await;
    assert_eq!(s, StatusCode::OK, "{b}");
    // A finite state beyond ±1e12 (it once overflowed into a 500) is the caller's mistake.
    let (s, b) = ask([1e155, 0.0]).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
    assert_eq!(b["error"]["code"], "invalid_query");
    let message = b["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("beyond the query limit of ±1e12"),
        "{message}"
    );
    // A legal state where the reward overflows has no answer: 422, naming why, not a 500.
    let (s, b) = ask([1000.0, 0.0]).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert_eq!(b["error"]["code"], "unanswerable");
    let message = b["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("not finite") || message.contains("evaluated to"),
        "{message}"
    );
    app.finish().await;
}
