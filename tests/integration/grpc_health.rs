//! The standard gRPC health service and server reflection answer (docs/design.md §5.2), without a token.
use crate::common;

use common::*;
use futures::StreamExt;
use std::time::Duration;
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
use tonic_reflection::pb::v1::ServerReflectionRequest;

/// Both reflection protocols list every service the server runs, themselves included.
fn assert_lists_services(names: Vec<String>) {
    for want in [
        "causalnav.v1.Planner",
        "grpc.health.v1.Health",
        "grpc.reflection.v1.ServerReflection",
        "grpc.reflection.v1alpha.ServerReflection",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
}

/// The overall status (`""`) and the Planner's.
async fn statuses(health: &mut HealthClient<Channel>) -> [ServingStatus; 2] {
    let mut out = [ServingStatus::Unknown; 2];
    for (slot, service) in out.iter_mut().zip(["", "causalnav.v1.Planner"]) {
        let reply = health
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        *slot = reply.status();
    }
    out
}

#[tokio::test]
async fn health_reports_the_planner_serving() {
    let app = TestApp::start().await;
    let mut health = HealthClient::new(app.channel().await);
    assert_eq!(statuses(&mut health).await, [ServingStatus::Serving; 2]);
    let err = health
        .check(HealthCheckRequest {
            service: "no.such.Service".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound);
    app.finish().await;
}

#[tokio::test]
async fn reflection_lists_services_and_describes_the_planner() {
    let app = TestApp::start().await;
    let mut refl = ServerReflectionClient::new(app.channel().await);
    let requests = vec![
        ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        },
        ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::FileContainingSymbol(
                "causalnav.v1.Planner".into(),
            )),
        },
    ];
    let mut replies = refl
        .server_reflection_info(futures::stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let first = replies.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = first.message_response else {
        panic!("expected a service list, got {first:?}");
    };
    assert_lists_services(list.service.into_iter().map(|s| s.name).collect());
    let second = replies.next().await.unwrap().unwrap();
    let Some(MessageResponse::FileDescriptorResponse(files)) = second.message_response else {
        panic!("expected a file descriptor, got {second:?}");
    };
    use prost::Message;
    let file = prost_types::FileDescriptorProto::decode(files.file_descriptor_proto[0].as_slice())
        .unwrap();
    assert_eq!(file.package(), "causalnav.v1");
    let planner = file.service.iter().find(|s| s.name() == "Planner").unwrap();
    let methods: Vec<&str> = planner.method.iter().map(|m| m.name()).collect();
    assert_eq!(
        methods,
        ["GetAction", "GetActions", "StreamActions", "GetPolicy"]
    );
    app.finish().await;
}

/// Health says what `/readyz` says: a replica that lacks a required policy is NOT_SERVING on
/// both the overall and the Planner's status, and turns SERVING once the policy is published.
#[tokio::test]
async fn health_follows_readiness() {
    let app = TestApp::start_with(|c| {
        c.require_policies = vec!["gate".into()];
        c.policy_refresh_ms = 50;
    })
    .await;
    let mut health = HealthClient::new(app.channel().await);
    let (status, body) = app.get("/readyz").await;
    assert_eq!(status, 503, "{body}");
    assert_eq!(statuses(&mut health).await, [ServingStatus::NotServing; 2]);
    let dataset = app.dataset_with(200, 3).await;
    app.plan(&plan_spec(&dataset, "gate", 64, "-(x*x + y*y)"))
        .await;
    let (status, body) = app.get("/readyz").await;
    assert_eq!(status, 200, "{body}");
    eventually("health to follow /readyz", Duration::from_secs(10), || {
        let mut health = health.clone();
        async move { (statuses(&mut health).await == [ServingStatus::Serving; 2]).then_some(()) }
    })
    .await;
    app.finish().await;
}

/// Clients that speak only the older reflection protocol get the same answers.
#[tokio::test]
async fn reflection_v1alpha_lists_the_same_services() {
    use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient as AlphaClient;
    use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest as AlphaRequest;
    use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse as AlphaResponse;
    use tonic_reflection::pb::v1alpha::ServerReflectionRequest as AlphaMessage;
    let app = TestApp::start().await;
    let mut refl = AlphaClient::new(app.channel().await);
    let request = AlphaMessage {
        host: String::new(),
        message_request: Some(AlphaRequest::ListServices(String::new())),
    };
    let mut replies = refl
        .server_reflection_info(futures::stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let first = replies.next().await.unwrap().unwrap();
    let Some(AlphaResponse::ListServicesResponse(list)) = first.message_response else {
        panic!("expected a service list, got {first:?}");
    };
    assert_lists_services(list.service.into_iter().map(|s| s.name).collect());
    app.finish().await;
}
