//! Two `causalnav serve` processes on one PostgreSQL database (docs/design.md §5): every job runs exactly
//! once, and both replicas answer queries for the published policies.
//! Needs `TEST_DATABASE_URL` (`.ci/run` sets it); otherwise prints a skip line.
use crate::common;

use std::ops::ControlFlow;
use std::time::Duration;

use causalnav::proto::planner_client::PlannerClient;
use causalnav::proto::ActionRequest;
use common::*;
use reqwest::StatusCode;
use tonic::transport::Channel;

#[tokio::test]
async fn two_replicas_run_each_job_once_and_both_answer() {
    let Some(pg) = PgSchema::create("two_replicas_run_each_job_once_and_both_answer").await else {
        return;
    };
    let url = pg.url.clone();

    let a = ServeProcess::spawn(&url, &["--lease-seconds", "3"]);
    let b = ServeProcess::spawn(&url, &["--lease-seconds", "3"]);
    let (ra, rb) = (&a.rest, &b.rest);
    let dataset = ra.create_dataset().await;
    let (s, up) = rb
        .upload(&dataset, NDJSON, ndjson(&transitions(300, 51)), None)
        .await;
    assert_eq!(s, StatusCode::CREATED, "{up}");

    // Six jobs, submitted alternately to both replicas, all publishing under one name.
    let mut jobs = Vec::new();
    for i in 0..6 {
        let rest = if i % 2 == 0 { ra } else { rb };
        jobs.push(
            rest.submit(&plan_spec(&dataset, "shared", 49, "-(x*x + y*y)"))
                .await,
        );
    }
    let finished = ra.wait_all_succeeded(&jobs, Duration::from_secs(600)).await;
    // Exactly once: one claim each, and six distinct versions 1..=6 under the name.
    for j in &finished {
        assert_eq!(j["attempts"], 1, "{j}");
    }
    let mut versions: Vec<u64> = finished
        .iter()
        .map(|j| j["artifact"]["version"].as_u64().unwrap())
        .collect();
    versions.sort_unstable();
    assert_eq!(versions, (1..=6).collect::<Vec<u64>>());
    let (_, pol) = rb.get("/v1/policies/shared").await;
    assert_eq!(pol["versions"].as_array().unwrap().len(), 6, "{pol}");

    // Both replicas answer for the current version (each follows the store within its refresh).
    let state = vec![0.5, -0.5];
    let mut replies = Vec::new();
    for grpc in [&a.grpc, &b.grpc] {
        let channel = Channel::from_shared(grpc.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let client = PlannerClient::new(channel);
        let reply = eventually_every(
            format!("{grpc} to answer with version 6"),
            Duration::from_secs(30),
            Duration::from_millis(100),
            || {
                let (mut client, state) = (client.clone(), state.clone());
                async move {
                    let r = client
                        .get_action(with_token(
                            ActionRequest {
                                policy: "shared".into(),
                                state,
                                feature: vec![0.7],
                                request_id: String::new(),
                            },
                            ROBOT,
                        ))
                        .await
                        .expect("GetAction")
                        .into_inner();
                    if r.policy_version == 6 {
                        ControlFlow::Break(r)
                    } else {
                        ControlFlow::Continue(format!("{r:?}"))
                    }
                }
            },
        )
        .await;
        replies.push(reply);
    }
    assert_eq!(replies[0], replies[1]);
    assert_eq!(a.terminate().code(), Some(0));
    assert_eq!(b.terminate().code(), Some(0));
    pg.drop_schema().await;
}
