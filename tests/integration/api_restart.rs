//! Durability (docs/design.md §5.4): a graceful restart on the same SQLite file gives the same answers,
//! and a SIGKILLed server's running plan job completes after a restart with a short lease, with
//! nothing acknowledged before the kill lost.
use crate::common;

use std::time::Duration;

use causalnav::proto::planner_client::PlannerClient;
use causalnav::proto::{ActionReply, ActionRequest};
use common::*;
use reqwest::StatusCode;
use tonic::transport::Channel;

async fn answers(grpc: &str, policy: &str, states: &[Vec<f64>]) -> Vec<ActionReply> {
    let channel = Channel::from_shared(grpc.to_owned())
        .unwrap()
        .connect()
        .await
        .expect("connect");
    let mut client = PlannerClient::new(channel);
    let mut out = Vec::new();
    for s in states {
        let r = client
            .get_action(with_token(
                ActionRequest {
                    policy: policy.into(),
                    state: s.clone(),
                    feature: vec![0.7],
                    request_id: String::new(),
                },
                ROBOT,
            ))
            .await
            .expect("GetAction")
            .into_inner();
        out.push(r);
    }
    out
}

#[tokio::test]
async fn graceful_restart_on_the_same_file_gives_the_same_answers() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(300, 31).await;
    let done = app
        .plan(&plan_spec(&dataset, "durable", 64, "-(x*x + y*y)"))
        .await;
    let states = query_states(25, 2.0, 9);
    let before = answers(&app.grpc, "durable", &states).await;
    let (_, ds_before) = app.get(&format!("/v1/datasets/{dataset}")).await;

    let dir = app.stop().await;
    let config = config_in(dir.path());
    let again = TestApp::start_in(dir, config).await;
    let (_, ds_after) = again.get(&format!("/v1/datasets/{dataset}")).await;
    assert_eq!(ds_before, ds_after);
    let job = done["id"].as_str().unwrap();
    let (_, job_after) = again.get(&format!("/v1/jobs/{job}")).await;
    assert_eq!(job_after["status"], "succeeded");
    assert_eq!(job_after["result"], done["result"]);
    let after = answers(&again.grpc, "durable", &states).await;
    assert_eq!(before, after);
    again.finish().await;
}

#[tokio::test]
async fn a_killed_server_s_plan_job_completes_after_restart() {
    let dir = tempfile::tempdir().unwrap();
    let url = sqlite_url(dir.path());
    let first = ServeProcess::spawn(&url, &["--lease-seconds", "2"]);
    let rest = first.rest.clone();
    let dataset = rest.dataset_with(400, 41).await;
    // A job big enough to be caught running.
    let job = rest
        .submit(&plan_spec(&dataset, "phoenix", 2500, "-(x*x + y*y)"))
        .await;
    rest.wait_running(&job, Duration::from_secs(120)).await;
    // One more acknowledged write just before the kill.
    let (s, b) = rest
        .upload(&dataset, NDJSON, ndjson(&transitions(50, 42)), None)
        .await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    first.kill();

    // The dead worker's 2 s lease expires unrenewed; the new process reclaims the job.
    let second = ServeProcess::spawn(&url, &["--lease-seconds", "2"]);
    let rest = second.rest.clone();
    let (_, ds) = rest.get(&format!("/v1/datasets/{dataset}")).await;
    assert_eq!(ds["count"], 450, "acknowledged rows were lost: {ds}");
    let last = rest
        .wait_job(&job, Duration::from_secs(600))
        .await
        .pop()
        .unwrap();
    assert_eq!(last["status"], "succeeded", "{last}");
    assert!(last["attempts"].as_u64().unwrap() >= 2, "{last}");
    let replies = answers(&second.grpc, "phoenix", &query_states(5, 1.0, 1)).await;
    assert!(replies.iter().all(|r| r.policy_version == 1));
    assert_eq!(second.terminate().code(), Some(0));
}
