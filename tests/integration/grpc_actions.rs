//! Fleet queries over real HTTP/2 (docs/design.md §5.2): GetAction, GetActions and StreamActions answer
//! exactly what the in-process `Policy::action` answers, and a version published under a running
//! stream takes effect between messages with no failed reply.
use crate::common;

use std::collections::HashMap;
use std::time::Duration;

use causalnav::proto::planner_client::PlannerClient;
use causalnav::proto::{ActionBatch, ActionReply, ActionRequest};
use causalnav_core::plan::Policy;
use common::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;
use tonic_types::StatusExt;

/// The stored policy `name@version`, decoded in-process.
async fn in_process(app: &TestApp, name: &str, version: u32) -> Policy {
    let blob = app
        .service()
        .store()
        .load_policy_blob(name, version.into())
        .await
        .expect("policy blob");
    Policy::from_bytes(&blob).expect("decodes")
}

/// A `StreamActions` stream with the robot token: where to send requests, and the replies.
async fn open_stream(
    client: &mut PlannerClient<Channel>,
    depth: usize,
) -> (mpsc::Sender<ActionRequest>, tonic::Streaming<ActionReply>) {
    let (tx, rx) = mpsc::channel(depth);
    let replies = client
        .stream_actions(with_token(ReceiverStream::new(rx), ROBOT))
        .await
        .expect("StreamActions")
        .into_inner();
    (tx, replies)
}

fn request(policy: &str, state: &[f64], id: usize) -> ActionRequest {
    ActionRequest {
        policy: policy.into(),
        state: state.to_vec(),
        feature: vec![0.7],
        request_id: format!("req-{id}"),
    }
}

/// The reply equals the in-process answer at `state`, bit for bit (same code, same bytes).
fn assert_same(reply: &ActionReply, policy: &Policy, state: &[f64]) {
    let want = policy.action(state, &[0.7]).expect("in-process answer");
    assert_eq!(reply.action as usize, want.action, "action at {state:?}");
    assert_eq!(
        reply.value.to_bits(),
        want.value.to_bits(),
        "value at {state:?}"
    );
    assert_eq!(reply.q_values.len(), want.q_values.len());
    assert_eq!(reply.q_defined.len(), want.q_values.len());
    // The core marks a missing score with NaN; the wire marks it in `q_defined`, with 0.
    for ((a, &defined), b) in reply
        .q_values
        .iter()
        .zip(&reply.q_defined)
        .zip(&want.q_values)
    {
        if b.is_finite() {
            assert!(defined, "q at {state:?}");
            assert_eq!(a.to_bits(), b.to_bits(), "q at {state:?}");
        } else {
            assert!(!defined && *a == 0.0, "undefined q at {state:?}: {a}");
        }
    }
    assert!(reply.error.is_none());
    assert_eq!(reply.out_of_support, want.out_of_support);
}

#[tokio::test]
async fn all_three_rpcs_equal_the_in_process_policy() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 11).await;
    app.plan(&plan_spec(&dataset, "unit", 64, "-(x*x + y*y)"))
        .await;
    let policy = in_process(&app, "unit", 1).await;
    let states = query_states(40, 2.5, 3);
    let mut client = app.planner().await;

    for (i, s) in states.iter().enumerate() {
        let r = client
            .get_action(with_token(request("unit", s, i), ROBOT))
            .await
            .expect("GetAction")
            .into_inner();
        assert_eq!(r.policy_version, 1);
        assert_eq!(r.request_id, format!("req-{i}"));
        assert_same(&r, &policy, s);
        let names = ["left", "stay", "right"];
        assert_eq!(r.action_name, names[r.action as usize]);
    }
    // The pinned form answers the same.
    let r = client
        .get_action(with_token(request("unit@1", &states[0], 0), ROBOT))
        .await
        .expect("pinned")
        .into_inner();
    assert_same(&r, &policy, &states[0]);

    let batch = client
        .get_actions(with_token(
            ActionBatch {
                policy: "unit".into(),
                requests: states
                    .iter()
                    .enumerate()
                    .map(|(i, s)| request("unit", s, i))
                    .collect(),
            },
            ROBOT,
        ))
        .await
        .expect("GetActions")
        .into_inner();
    assert_eq!(batch.policy_version, 1);
    assert_eq!(batch.replies.len(), states.len());
    for (r, s) in batch.replies.iter().zip(&states) {
        assert_same(r, &policy, s);
    }
    // A request naming another policy than its batch is refused, naming which one.
    let mut mixed: Vec<ActionRequest> = states
        .iter()
        .enumerate()
        .map(|(i, s)| request("", s, i))
        .collect();
    mixed[1].policy = "other".into();
    let err = client
        .get_actions(with_token(
            ActionBatch {
                policy: "unit".into(),
                requests: mixed,
            },
            ROBOT,
        ))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(
        err.message().contains("requests[1].policy"),
        "{}",
        err.message()
    );

    let (tx, mut replies) = open_stream(&mut client, 8).await;
    for (i, s) in states.iter().enumerate() {
        tx.send(request("unit", s, i)).await.unwrap();
        let r = replies.message().await.expect("reply").expect("open");
        assert_eq!(r.request_id, format!("req-{i}"));
        assert_same(&r, &policy, s);
    }
    drop(tx);
    assert!(replies.message().await.expect("clean end").is_none());

    // A wrong dimension is a typed INVALID_ARGUMENT naming the field.
    let err = client
        .get_action(with_token(request("unit", &[1.0], 0), ROBOT))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(err.message().contains("state"), "{}", err.message());
    // A finite but absurd state (it once overflowed into a 500 / INTERNAL) is a typed
    // INVALID_ARGUMENT naming the value and the limit.
    let err = client
        .get_action(with_token(request("unit", &[1e155, 0.0], 0), ROBOT))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(
        err.message()
            .contains("`state[0]` = 1e155 is beyond the query limit of ±1e12"),
        "{}",
        err.message()
    );
    let err = client
        .get_action(with_token(request("unit@9", &states[0], 0), ROBOT))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound);
    // The status carries the REST body's code and details as google.rpc details.
    let info = err.get_details_error_info().expect("ErrorInfo");
    assert_eq!(
        (info.reason.as_str(), info.domain.as_str()),
        ("not_found", "causalnav")
    );
    assert_eq!(
        info.metadata.get("kind").map(String::as_str),
        Some("policy version")
    );
    let err = client
        .get_actions(with_token(
            ActionBatch {
                policy: "unit@x".into(),
                requests: vec![request("", &states[0], 0)],
            },
            ROBOT,
        ))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    let bad = err.get_details_bad_request().expect("BadRequest");
    assert_eq!(bad.field_violations.len(), 1);
    assert_eq!(bad.field_violations[0].field, "policy");

    // On a stream, a message that cannot be answered gets its error in its reply, and the
    // stream answers the next message as if nothing had happened.
    let (tx, mut replies) = open_stream(&mut client, 8).await;
    tx.send(request("unit", &[1.0], 0)).await.unwrap();
    let r = replies.message().await.expect("reply").expect("open");
    let e = r.error.as_ref().expect("an error reply");
    assert_eq!(r.request_id, "req-0");
    assert_eq!(e.code, tonic::Code::InvalidArgument as i32);
    assert_eq!(e.reason, "invalid_query");
    assert!(
        e.message.contains("`state` has 1 values, expected 2"),
        "{}",
        e.message
    );
    tx.send(request("nosuch", &states[0], 1)).await.unwrap();
    let r = replies.message().await.expect("reply").expect("open");
    assert_eq!(
        r.error.as_ref().map(|e| e.code),
        Some(tonic::Code::NotFound as i32)
    );
    tx.send(request("unit", &states[0], 2)).await.unwrap();
    let r = replies.message().await.expect("reply").expect("open");
    assert_eq!(r.request_id, "req-2");
    assert_same(&r, &policy, &states[0]);
    drop(tx);
    assert!(replies.message().await.expect("clean end").is_none());
    app.finish().await;
}

#[tokio::test]
async fn a_version_swap_under_a_running_stream_fails_nothing() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 12).await;
    app.plan(&plan_spec(&dataset, "swap", 64, "-(x*x + y*y)"))
        .await;
    let states = query_states(16, 2.5, 5);
    let mut client = app.planner().await;
    let (tx, mut replies) = open_stream(&mut client, 4).await;

    // Publish version 2 (a different reward, so answers differ) while the stream keeps going.
    let app_ref = &app;
    let publish = async move {
        app_ref
            .plan(&plan_spec(&dataset, "swap", 64, "-((x-1)*(x-1) + y*y)"))
            .await
    };
    let stream = async move {
        let mut seen = Vec::new();
        let mut i = 0usize;
        // Keep asking until version 2 has answered a while; the bound only stops a broken test.
        // A load loop rather than a poll (every reply is checked and kept), so not `eventually`.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(300);
        let mut after_swap = 0;
        while after_swap < 50 {
            assert!(
                tokio::time::Instant::now() < deadline,
                "version 2 never answered"
            );
            let s = &states[i % states.len()];
            tx.send(request("swap", s, i)).await.expect("send");
            let r = replies
                .message()
                .await
                .expect("no reply may fail")
                .expect("stream stays open");
            assert_eq!(r.request_id, format!("req-{i}"));
            if r.policy_version == 2 {
                after_swap += 1;
            }
            seen.push((s.clone(), r));
            i += 1;
            // Paces the load: a request every few ms spans the publication without a tight loop
            // competing with the plan job that publishes version 2.
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        seen
    };
    let (_, seen) = tokio::join!(publish, stream);

    let mut policies = HashMap::new();
    for v in [1u32, 2] {
        policies.insert(u64::from(v), in_process(&app, "swap", v).await);
    }
    let mut last = 0;
    for (s, r) in &seen {
        // Every reply names one version, versions never go back, and the answer is that
        // version's answer.
        assert!(r.policy_version == 1 || r.policy_version == 2, "{r:?}");
        assert!(r.policy_version >= last, "version went back");
        last = r.policy_version;
        assert_same(r, &policies[&r.policy_version], s);
    }
    assert!(seen.iter().any(|(_, r)| r.policy_version == 1));
    app.finish().await;
}
