//! The routes behind the dashboard (docs/design.md §5.5) through the real server: the embedded
//! page and assets, a dataset's coverage slice, a policy's slice against its own action answers,
//! the live job stream, and each one's refusals by field.
use crate::common;

use std::time::{Duration, Instant};

use common::*;
use futures::StreamExt;
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};

/// Transitions where `left` is only logged at x < 0, `right` only at x > 0, `stay` anywhere.
fn split_transitions(n: usize) -> Vec<Value> {
    transitions(n, 77)
        .into_iter()
        .map(|mut r| {
            let x = r["state"][0].as_f64().unwrap();
            let a = r["action"].as_u64().unwrap();
            let a = match a {
                1 => 1,
                _ if x < 0.0 => 0,
                _ => 2,
            };
            let vx = [-1.0, 0.0, 1.0][a as usize];
            r["action"] = json!(a);
            r["next_state"][0] = json!(x + 0.1 * vx);
            r
        })
        .collect()
}

#[tokio::test]
async fn the_page_and_its_assets_are_served_without_a_token() {
    let app = TestApp::start().await;
    let open = app.token(None);
    let mut total = 0;
    for (path, ty) in [
        ("/ui", "text/html"),
        ("/ui/", "text/html"),
        ("/ui/app.js", "text/javascript"),
        ("/ui/app.css", "text/css"),
    ] {
        let resp = open.request(Method::GET, path).send().await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK, "{path}");
        let headers = resp.headers().clone();
        let content_type = headers["content-type"].to_str().unwrap();
        assert!(content_type.starts_with(ty), "{path}: {content_type}");
        let csp = headers["content-security-policy"].to_str().unwrap();
        assert!(csp.contains("script-src 'self'"), "{path}: {csp}");
        let body = resp.text().await.unwrap();
        if path != "/ui/" {
            total += body.len();
        }
        if path == "/ui" {
            assert!(body.contains("/ui/app.js") && body.contains("/ui/app.css"));
        }
    }
    // The first-load budget is 300 KB; the page must not drift towards it unnoticed.
    assert!(
        total < 150_000,
        "the page and its assets weigh {total} bytes"
    );
    // The page's routes are in the API document like every other.
    let (_, doc) = open.get("/openapi.json").await;
    for path in [
        "/ui",
        "/ui/{asset}",
        "/v1/datasets/{id}/coverage",
        "/v1/policies/{name}/slice",
        "/v1/jobs/events",
    ] {
        assert!(
            doc["paths"][path]["get"].is_object(),
            "{path} is not in /openapi.json"
        );
    }
    let (s, body) = open.get("/ui/secrets.json").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert_eq!(body["error"]["code"], "not_found", "{body}");
    // The data routes the page calls still need the admin token.
    let (s, _) = open.get("/v1/jobs/events").await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let (s, _) = app.token(Some(ROBOT)).get("/v1/policies/p/slice").await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    app.finish().await;
}

#[tokio::test]
async fn coverage_shows_where_each_action_was_logged() {
    let app = TestApp::start().await;
    let dataset = app.create_dataset().await;
    let rows = split_transitions(3000);
    let (s, b) = app.upload(&dataset, NDJSON, ndjson(&rows), None).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");

    let (s, cov) = app
        .get(&format!(
            "/v1/datasets/{dataset}/coverage?grid=8&points=1000"
        ))
        .await;
    assert_eq!(s, StatusCode::OK, "{cov}");
    assert_eq!(cov["total"], 3000);
    assert_eq!(cov["estimator"], "ipw");
    assert_eq!(cov["actions"], json!(["left", "stay", "right"]));
    // A fixed stride of ⌈3000/1000⌉ = 3 rows.
    let points = cov["points"].as_array().unwrap();
    assert_eq!(points.len(), 1000);
    for (k, p) in points.iter().enumerate() {
        let row = &rows[3 * k];
        assert_eq!(p[0], row["state"][0]);
        assert_eq!(p[1], row["state"][1]);
        assert_eq!(
            p[2].as_f64().unwrap() as u64,
            row["action"].as_u64().unwrap()
        );
    }
    let (x, grid) = (&cov["x"], 8usize);
    let (lo, hi) = (x["min"].as_f64().unwrap(), x["max"].as_f64().unwrap());
    let cells = &cov["cells"];
    assert_eq!(cells["ess"].as_array().unwrap().len(), grid * grid);
    let mut far_left = 0;
    let mut far_right = 0;
    for k in 0..grid * grid {
        let i = k % grid;
        let centre = lo + (hi - lo) * (i as f64 + 0.5) / grid as f64;
        let defined = |a: usize| cells["defined"][k][a].as_bool().unwrap();
        let n = |a: usize| cells["n"][k][a].as_u64().unwrap();
        for a in 0..3 {
            let ess = cells["ess"][k][a].as_f64().unwrap_or(0.0);
            // (Σw)²/Σw² never exceeds the number of weights.
            assert!(
                ess <= n(a) as f64 + 1e-9,
                "cell {k} action {a}: ESS {ess} > n {}",
                n(a)
            );
        }
        assert!(
            defined(1),
            "stay is logged everywhere; cell {k} says undefined"
        );
        // N(u) (k = 64, the feature among the metric dimensions) reaches about 0.8 along x here.
        if centre > 1.2 {
            far_right += 1;
            assert_eq!(n(0), 0, "cell {k} at x = {centre} has left neighbours");
            assert!(
                !defined(0),
                "IPW of `left` at x = {centre} must be undefined"
            );
            assert!(cells["unknown"][k][0].as_bool().unwrap());
            assert!(defined(2) && n(2) > 0);
        }
        if centre < -1.2 {
            far_left += 1;
            assert_eq!(n(2), 0, "cell {k} at x = {centre} has right neighbours");
            assert!(!defined(2));
            assert!(defined(0) && n(0) > 0);
        }
    }
    assert!(far_left >= 16 && far_right >= 16, "{far_left} {far_right}");

    // The y axis and the point fixing the rest can be chosen; the same request, the same answer.
    let (s, again) = app
        .get(&format!(
            "/v1/datasets/{dataset}/coverage?x=1&y=0&grid=8&points=1000&at=0,0,0.7&estimator=dr"
        ))
        .await;
    assert_eq!(s, StatusCode::OK, "{again}");
    assert_eq!(again["x"]["name"], "y");
    assert_eq!(again["at"], json!([0.0, 0.0, 0.7]));
    assert_eq!(again["estimator"], "dr");
    app.finish().await;
}

#[tokio::test]
async fn bad_slices_are_refused_by_field() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 3).await;
    let cases = [
        ("x=2", "x"),
        ("x=1&y=1", "y"),
        ("grid=1", "grid"),
        ("grid=65", "grid"),
        ("at=1,2", "at"),
        ("at=1,nope,2", "at"),
        ("points=20001", "points"),
        ("estimator=magic", "query"),
        ("colour=red", "query"),
    ];
    for (query, field) in cases {
        let (s, body) = app
            .get(&format!("/v1/datasets/{dataset}/coverage?{query}"))
            .await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{query}: {body}");
        assert_eq!(body["error"]["code"], "bad_request", "{query}: {body}");
        assert_eq!(body["error"]["field"], field, "{query}: {body}");
    }
    let (s, body) = app.get("/v1/policies/none/slice").await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{body}");
    let (s, body) = app
        .get("/v1/datasets/00000000-0000-0000-0000-000000000000/coverage")
        .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{body}");
    app.finish().await;
}

#[tokio::test]
async fn a_policy_slice_agrees_with_the_policy_answers() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(2000, 9).await;
    let done = app
        .plan(&plan_spec(&dataset, "track", 64, "-(x*x + y*y)"))
        .await;
    // The plan's per-iteration history, one report per iteration.
    let history = done["result"]["history"].as_array().expect("history");
    assert_eq!(
        history.len() as u64,
        done["result"]["iterations"].as_u64().unwrap()
    );
    for (k, h) in history.iter().enumerate() {
        assert_eq!(h["iteration"].as_u64().unwrap(), k as u64 + 1);
        assert!(h["residual"].is_number() && h["times"].is_object(), "{h}");
    }

    let (s, slice) = app.get("/v1/policies/track/slice?grid=8&at=0,0,0.7").await;
    assert_eq!(s, StatusCode::OK, "{slice}");
    assert_eq!(slice["version"], 1);
    assert_eq!(slice["support"].as_array().unwrap().len(), 64);
    let (x, y) = (&slice["x"], &slice["y"]);
    let span = |a: &Value, i: usize| {
        let (lo, hi) = (a["min"].as_f64().unwrap(), a["max"].as_f64().unwrap());
        lo + (hi - lo) * (i as f64 + 0.5) / 8.0
    };
    let robot = app.token(Some(ROBOT));
    let mut answered = 0;
    for k in 0..64 {
        let state = [span(x, k % 8), span(y, k / 8)];
        let (s, ans) = robot
            .post(
                "/v1/policies/track/action",
                &json!({"state": state, "feature": [0.7]}),
            )
            .await;
        match slice["action"][k].as_u64() {
            Some(a) => {
                answered += 1;
                assert_eq!(s, StatusCode::OK, "{ans}");
                assert_eq!(ans["action"].as_u64(), Some(a), "cell {k}");
                let v = slice["value"][k].as_f64().unwrap();
                assert!((ans["value"].as_f64().unwrap() - v).abs() <= 1e-12 * v.abs().max(1.0));
                assert_eq!(
                    ans["out_of_support"], slice["out_of_support"][k],
                    "cell {k}"
                );
            }
            None => assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "cell {k}: {ans}"),
        }
    }
    assert!(answered > 32, "only {answered} of 64 cells have an answer");
    let (s, pinned) = app
        .get("/v1/policies/track/slice?grid=8&at=0,0,0.7&version=1")
        .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(pinned["action"], slice["action"]);
    let (s, _) = app.get("/v1/policies/track/slice?version=2").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    app.finish().await;
}

/// Read `event: job` events from an SSE response until it ends or `timeout` passes.
async fn read_events(
    resp: reqwest::Response,
    until: impl Fn(&[Value]) -> bool,
) -> (Vec<Value>, bool) {
    let mut stream = resp.bytes_stream();
    let mut buf = String::new();
    let mut events = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let next = tokio::time::timeout_at(deadline.into(), stream.next()).await;
        let chunk = match next {
            Ok(Some(chunk)) => chunk.expect("stream chunk"),
            Ok(None) => return (events, true),
            Err(_) => panic!("no end after 300 s; events: {events:?}"),
        };
        buf.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = buf.find("\n\n") {
            let block: String = buf.drain(..end + 2).collect();
            let mut kind = "";
            let mut data = String::new();
            for line in block.lines() {
                if let Some(v) = line.strip_prefix("event:") {
                    kind = if v.trim() == "job" { "job" } else { "other" };
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim_start());
                }
            }
            match kind {
                "job" => events.push(serde_json::from_str(&data).expect("a JobView")),
                "other" => panic!("unexpected event: {block}"),
                _ => {} // a keep-alive comment
            }
        }
        if until(&events) {
            return (events, false);
        }
    }
}

#[tokio::test]
async fn the_job_stream_follows_a_job_to_its_end() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(2000, 4).await;
    let job = app
        .submit(&plan_spec(&dataset, "watched", 400, "-(x*x + y*y)"))
        .await;
    let resp = app
        .request(Method::GET, &format!("/v1/jobs/events?job={job}"))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(resp.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/event-stream"));
    let (events, ended) = read_events(resp, |_| false).await;
    assert!(ended, "the stream of one job ends after it finishes");
    assert!(!events.is_empty());
    assert!(events.iter().all(|e| e["id"] == job.as_str()));
    let progress: Vec<f64> = events
        .iter()
        .map(|e| e["progress"].as_f64().unwrap())
        .collect();
    assert!(
        progress.windows(2).all(|w| w[0] <= w[1]),
        "progress went back: {progress:?}"
    );
    let last = events.last().unwrap();
    assert_eq!(last["status"], "succeeded", "{last}");
    assert_eq!(last["progress"], 1.0);
    // Consecutive events differ: a watch reports changes, not every poll.
    for w in events.windows(2) {
        let mark = |e: &Value| {
            (
                e["status"].clone(),
                e["stage"].clone(),
                e["progress"].clone(),
            )
        };
        assert_ne!(mark(&w[0]), mark(&w[1]), "{:?}", w);
    }

    // A finished job: one event, then the end.
    let resp = app
        .request(Method::GET, &format!("/v1/jobs/events?job={job}"))
        .send()
        .await
        .unwrap();
    let (events, ended) = read_events(resp, |_| false).await;
    assert!(ended);
    assert_eq!(events.len(), 1);

    for (query, status, field) in [
        ("job=nope", StatusCode::BAD_REQUEST, Some("job")),
        (
            "job=00000000-0000-0000-0000-000000000000",
            StatusCode::NOT_FOUND,
            None,
        ),
        ("jobs=1", StatusCode::BAD_REQUEST, Some("query")),
    ] {
        let (s, body) = app.get(&format!("/v1/jobs/events?{query}")).await;
        assert_eq!(s, status, "{query}: {body}");
        if let Some(f) = field {
            assert_eq!(body["error"]["field"], f, "{query}: {body}");
        }
    }
    app.finish().await;
}

#[tokio::test]
async fn the_job_stream_lists_the_newest_jobs_then_each_new_one() {
    let app = TestApp::start_with(|c| c.workers = 0).await;
    let dataset = app.dataset_with(400, 6).await;
    let first = app
        .submit(&plan_spec(&dataset, "a", 64, "-(x*x + y*y)"))
        .await;
    // Jobs are ordered by creation time in ms, ties by id: two submits in one millisecond
    // would list in the order of their random ids.
    tokio::time::sleep(Duration::from_millis(5)).await;
    let second = app
        .submit(&plan_spec(&dataset, "b", 64, "-(x*x + y*y)"))
        .await;
    let resp = app
        .request(Method::GET, "/v1/jobs/events")
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let submitted = std::sync::Mutex::new(None::<String>);
    let app_ref = &app;
    let stream = read_events(resp, |events| events.len() >= 3);
    let submit_third = async {
        // After the snapshot has had time to arrive, a new job appears in the stream.
        tokio::time::sleep(Duration::from_millis(600)).await;
        let id = app_ref
            .submit(&plan_spec(&dataset, "c", 64, "-(x*x + y*y)"))
            .await;
        *submitted.lock().unwrap() = Some(id);
    };
    let ((events, ended), ()) = tokio::join!(stream, submit_third);
    assert!(!ended, "the list stream stays open");
    let ids: Vec<&str> = events.iter().map(|e| e["id"].as_str().unwrap()).collect();
    // The snapshot, newest first, then the new job.
    let third = submitted.lock().unwrap().clone().unwrap();
    assert_eq!(ids, vec![second.as_str(), first.as_str(), third.as_str()]);
    assert!(events.iter().all(|e| e["status"] == "queued"));
    app.finish_with_jobs_left("a server without workers keeps its jobs queued")
        .await;
}
