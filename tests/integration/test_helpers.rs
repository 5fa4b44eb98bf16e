//! The shared test helpers can fail: `eventually` gives up at its timeout naming what it awaited
//! and what it last saw, and a `TestApp` whose test ends with a job still queued fails, at
//! `finish()`, when dropped, and after a restart hand-over.
use crate::common;

use std::ops::ControlFlow;
use std::time::Duration;

use common::*;

#[tokio::test]
async fn eventually_returns_the_first_ready_value() {
    let mut polls = 0;
    let got = eventually("the third poll", Duration::from_secs(10), || {
        polls += 1;
        let n = polls;
        async move { (n == 3).then_some(n * 10) }
    })
    .await;
    assert_eq!((got, polls), (30, 3));
    eventually("true", Duration::from_secs(10), || async { true }).await;
}

#[tokio::test]
#[should_panic(expected = "waiting for the impossible (")]
async fn eventually_times_out_naming_what_it_awaited() {
    eventually("the impossible", Duration::from_millis(200), || async {
        false
    })
    .await;
}

#[tokio::test]
#[should_panic(expected = "; last seen: seven is still 7")]
async fn eventually_names_the_last_observation() {
    eventually("seven to change", Duration::from_millis(200), || async {
        ControlFlow::<(), _>::Continue("seven is still 7")
    })
    .await;
}

#[tokio::test]
#[should_panic(expected = "poll 1 was still running at the deadline")]
async fn a_hung_poll_cannot_outlast_the_timeout() {
    eventually("a reply", Duration::from_millis(200), || {
        std::future::pending::<bool>()
    })
    .await;
}

/// A server that runs no jobs, with one queued.
async fn app_with_a_queued_job() -> (TestApp, String) {
    let app = TestApp::start_with(|c| c.workers = 0).await;
    let dataset = app.dataset_with(50, 1).await;
    let job = app.submit(&plan_spec(&dataset, "left", 16, "-(x*x)")).await;
    (app, job)
}

#[tokio::test]
#[should_panic(expected = "the test ended with 1 job(s) still queued or running")]
async fn finish_fails_while_a_job_is_queued() {
    let (app, _) = app_with_a_queued_job().await;
    app.finish().await;
}

#[tokio::test]
#[should_panic(expected = "TestApp dropped with 1 job(s) still queued or running")]
async fn dropping_the_app_while_a_job_is_queued_fails() {
    let (app, job) = app_with_a_queued_job().await;
    assert_eq!(app.job(&job).await["status"], "queued");
    drop(app);
}

#[tokio::test]
#[should_panic(expected = "the test ended with 1 job(s) still queued or running")]
async fn a_restart_takes_the_check_over() {
    let (front, _) = app_with_a_queued_job().await;
    let dir = front.stop().await;
    let mut config = config_in(dir.path());
    config.workers = 0;
    TestApp::start_in(dir, config).await.finish().await;
}

#[tokio::test]
async fn a_test_may_leave_a_job_queued_saying_why() {
    let (app, _) = app_with_a_queued_job().await;
    app.finish_with_jobs_left("this test checks the opt-out")
        .await;
}

#[tokio::test]
async fn a_drained_queue_finishes_cleanly() {
    let (app, job) = app_with_a_queued_job().await;
    let (s, b) = app
        .post(&format!("/v1/jobs/{job}/cancel"), &serde_json::json!({}))
        .await;
    assert_eq!(s, reqwest::StatusCode::OK, "{b}");
    app.finish().await;
}
