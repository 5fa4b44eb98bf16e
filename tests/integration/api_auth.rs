//! Bearer-token auth on both protocols (docs/design.md §5.3): 401/UNAUTHENTICATED for missing or wrong
//! tokens, 403/PERMISSION_DENIED for an under-scoped one; operational routes stay open.
use crate::common;

use causalnav::proto::{ActionRequest, PolicyRequest};
use common::*;
use reqwest::{Method, StatusCode};
use serde_json::json;

#[tokio::test]
async fn rest_rejects_missing_wrong_and_underscoped_tokens() {
    let app = TestApp::start().await;
    let schema = schema_body();
    // Missing token.
    let (s, b) = app.token(None).post("/v1/datasets", &schema).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED, "{b}");
    assert_eq!(b["error"]["code"], "unauthenticated");
    // Wrong token, including a prefix of the real one.
    for bad in [
        "nope",
        &ADMIN[..ADMIN.len() - 1],
        "test-admin-token-0123456789x",
    ] {
        let (s, _) = app.token(Some(bad)).post("/v1/datasets", &schema).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{bad}");
    }
    // Robot token on an admin route.
    let (s, b) = app.token(Some(ROBOT)).post("/v1/datasets", &schema).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "{b}");
    assert_eq!(b["error"]["code"], "permission_denied");
    assert_eq!(b["error"]["needed_scope"], "admin");
    let (s, _) = app.token(Some(ROBOT)).get("/v1/jobs").await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    // Robot and admin tokens may both query; the policy does not exist, so they get past auth
    // to a 404, while no token stops at 401.
    let q = json!({"state": [0.0, 0.0], "feature": [0.5]});
    let (s, _) = app.token(None).post("/v1/policies/none/action", &q).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    for t in [ROBOT, ADMIN] {
        let (s, b) = app
            .token(Some(t))
            .post("/v1/policies/none/action", &q)
            .await;
        assert_eq!(s, StatusCode::NOT_FOUND, "{b}");
    }
    // Admin succeeds.
    let (s, _) = app.token(Some(ADMIN)).post("/v1/datasets", &schema).await;
    assert_eq!(s, StatusCode::CREATED);
    // Operational routes need no token.
    for path in ["/healthz", "/readyz", "/openapi.json"] {
        let (s, _) = app.token(None).get(path).await;
        assert_eq!(s, StatusCode::OK, "{path}");
    }
    let metrics = app
        .token(None)
        .request(Method::GET, "/metrics")
        .send()
        .await
        .unwrap();
    assert_eq!(metrics.status(), StatusCode::OK);
    let text = metrics.text().await.unwrap();
    // The 403 above was recorded under its route template, not the raw path.
    assert!(
        text.contains("route=\"/v1/datasets\"") && text.contains("status=\"403\""),
        "{text}"
    );
    app.finish().await;
}

#[tokio::test]
async fn grpc_rejects_missing_wrong_and_underscoped_tokens() {
    let app = TestApp::start().await;
    let mut client = app.planner().await;
    let req = || ActionRequest {
        policy: "none".into(),
        state: vec![0.0, 0.0],
        feature: vec![0.5],
        request_id: "r1".into(),
    };
    let info = || PolicyRequest {
        policy: "none".into(),
    };
    // Missing token.
    let err = client
        .get_action(tonic::Request::new(req()))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unauthenticated);
    // Wrong tokens.
    for bad in ["wrong-token-wrong-token", &ROBOT[..ROBOT.len() - 1]] {
        let err = client.get_action(with_token(req(), bad)).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated, "{bad}");
        let err = client
            .get_policy(with_token(info(), bad))
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated, "{bad}");
    }
    // Under-scoped: policy details are admin data, a robot may only query actions.
    let err = client
        .get_policy(with_token(info(), ROBOT))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err:?}");
    // Robot and admin get past auth on queries (the policy does not exist), admin on GetPolicy.
    for t in [ROBOT, ADMIN] {
        let err = client.get_action(with_token(req(), t)).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::NotFound, "{err:?}");
    }
    let err = client
        .get_policy(with_token(info(), ADMIN))
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound, "{err:?}");
    app.finish().await;
}
