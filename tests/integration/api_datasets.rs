//! Datasets and uploads over real HTTP (docs/design.md §5.1): three formats, atomic rejection with row and
//! column, idempotent retry, the size limit.
use crate::common;

use common::*;
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};

#[tokio::test]
async fn create_list_and_show_dataset() {
    let app = TestApp::start().await;
    let id = app.create_dataset().await;
    let (status, list) = app.get("/v1/datasets").await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(list.as_array().map(Vec::len), Some(1));
    assert_eq!(list[0]["id"], id.as_str());
    let (status, one) = app.get(&format!("/v1/datasets/{id}")).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(one["name"], "unit-track");
    assert_eq!(one["count"], 0);
    assert_eq!(one["counts_per_action"][2]["action"], "right");
    // Unknown and malformed ids.
    let (status, body) = app
        .get("/v1/datasets/00000000-0000-0000-0000-000000000000")
        .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(body["error"]["code"], "not_found");
    let (status, body) = app.get("/v1/datasets/not-a-uuid").await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(body["error"]["field"], "id");
    app.finish().await;
}

#[tokio::test]
async fn invalid_schema_is_rejected_with_the_rule() {
    let app = TestApp::start().await;
    let mut schema = schema_body();
    schema["actions"][1]["params"] = json!([0.0]);
    let (status, body) = app.post("/v1/datasets", &schema).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(body["error"]["code"], "invalid_schema");
    assert!(body["error"]["message"].as_str().unwrap().contains("stay"));
    // A misspelt key (`feature` for `features`) once made a dataset without features; unknown
    // keys are errors at the top and inside every dimension and action, and nothing is created.
    let mut typo = schema_body();
    let features = typo.as_object_mut().unwrap().remove("features").unwrap();
    typo["feature"] = features;
    let mut nested = schema_body();
    nested["state"][0]["knd"] = json!("angle");
    for (body, key) in [(typo, "feature"), (nested, "knd")] {
        let (status, reply) = app.post("/v1/datasets", &body).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{reply}");
        let message = reply["error"]["message"].as_str().unwrap();
        assert!(
            message.contains(&format!("unknown field `{key}`")),
            "{message}"
        );
    }
    let (_, list) = app.get("/v1/datasets").await;
    assert_eq!(list.as_array().unwrap().len(), 0);
    // A known route with the wrong method: 405 with the §5.1 body, not an empty one.
    let resp = app
        .request(Method::DELETE, "/v1/datasets")
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::METHOD_NOT_ALLOWED);
    let body: Value = resp.json().await.unwrap();
    assert_eq!(body["error"]["code"], "method_not_allowed");
    assert_eq!(body["error"]["method"], "DELETE");
    // A body that is not JSON at all still gets the §5.1 error body.
    let resp = app
        .request(Method::POST, "/v1/datasets")
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::BAD_REQUEST);
    let body: Value = resp.json().await.unwrap();
    assert_eq!(body["error"]["code"], "bad_request");
    app.finish().await;
}

#[tokio::test]
async fn upload_then_count_in_all_three_formats() {
    let app = TestApp::start().await;
    let id = app.create_dataset().await;
    let rows = transitions(120, 1);
    let (s, b) = app
        .upload(&id, "application/x-ndjson", ndjson(&rows[..50]), None)
        .await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    assert_eq!(b["inserted"], 50);
    assert_eq!(app.count(&id).await, 50);
    let (s, b) = app.upload(&id, "text/csv", csv(&rows[50..90]), None).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    assert_eq!(app.count(&id).await, 90);
    let array = Value::Array(rows[90..].to_vec()).to_string();
    let (s, b) = app.upload(&id, "application/json", array, None).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    assert_eq!(b["total"], 120);
    assert_eq!(app.count(&id).await, 120);
    // Counts per action add up to the rows uploaded, by the actions in the rows.
    let (_, one) = app.get(&format!("/v1/datasets/{id}")).await;
    let mut expected = [0u64; 3];
    for r in &rows {
        expected[r["action"].as_u64().unwrap() as usize] += 1;
    }
    for (a, n) in expected.iter().enumerate() {
        assert_eq!(one["counts_per_action"][a]["count"], *n);
    }
    app.finish().await;
}

#[tokio::test]
async fn malformed_uploads_name_row_and_column_and_change_nothing() {
    let app = TestApp::start().await;
    let id = app.create_dataset().await;
    let good = transitions(10, 2);
    let (s, _) = app
        .upload(&id, "application/x-ndjson", ndjson(&good), None)
        .await;
    assert_eq!(s, StatusCode::CREATED);

    let rows = transitions(5, 3);
    let mut text: Vec<String> = rows.iter().map(Value::to_string).collect();
    // (what is broken, the NDJSON body, expected row, expected column)
    let mut cases: Vec<(&str, String, u64, &str)> = Vec::new();
    let mut bad_number = text.clone();
    bad_number[2] = bad_number[2].replacen("\"t\":2", "\"t\":\"two\"", 1);
    cases.push(("bad number", bad_number.join("\n"), 3, "t"));
    let mut wrong_dim = rows.clone();
    wrong_dim[3]["state"] = json!([1.0]);
    cases.push(("wrong dimension", ndjson(&wrong_dim), 4, "state"));
    let mut unknown_action = rows.clone();
    unknown_action[1]["action"] = json!("fly");
    cases.push(("unknown action", ndjson(&unknown_action), 2, "action"));
    // Optional columns are consistent with the dataset, whose 10 rows have none.
    let mut all = rows.clone();
    for r in &mut all {
        r["reward"] = json!(1.0);
    }
    cases.push(("reward new to the dataset", ndjson(&all), 1, "reward"));
    // A misspelt optional field would otherwise drop the propensity silently.
    let mut unknown_field = rows.clone();
    unknown_field[2]["propensty"] = json!(0.5);
    cases.push(("unknown field", ndjson(&unknown_field), 3, "propensty"));
    let half = text[4].len() / 2;
    text[4].truncate(half);
    cases.push(("truncated line", text.join("\n"), 5, ""));
    for (what, body, row, column) in cases {
        let (s, b) = app.upload(&id, "application/x-ndjson", body, None).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{what}: {b}");
        assert_eq!(b["error"]["row"], row, "{what}: {b}");
        if !column.is_empty() {
            assert_eq!(b["error"]["column"], column, "{what}: {b}");
        }
        assert_eq!(app.count(&id).await, 10, "{what} changed the count");
    }
    // ... and all-or-none within an upload: on an empty dataset, row 4 lacks the propensity
    // that rows 1–3 carry.
    let fresh = app.create_dataset().await;
    let mut partial = rows.clone();
    for r in partial.iter_mut().take(3) {
        r["propensity"] = json!(0.5);
    }
    let (s, b) = app
        .upload(&fresh, "application/x-ndjson", ndjson(&partial), None)
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
    assert_eq!(
        (b["error"]["row"].as_u64(), b["error"]["column"].as_str()),
        (Some(4), Some("propensity")),
        "{b}"
    );
    let reason = b["error"]["reason"].as_str().unwrap();
    assert_eq!(reason, "absent here but present in row 1 of this upload");
    assert_eq!(app.count(&fresh).await, 0);
    // A NaN in CSV (JSON cannot spell NaN): row 2, column next_y.
    let mut table = csv(&rows);
    let lines: Vec<&str> = table.lines().collect();
    let mut fields: Vec<String> = lines[2].split(',').map(str::to_owned).collect();
    fields[7] = "NaN".into();
    let mut rebuilt: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    rebuilt[2] = fields.join(",");
    table = rebuilt.join("\n") + "\n";
    let (s, b) = app.upload(&id, "text/csv", table, None).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
    assert_eq!(b["error"]["row"], 2, "{b}");
    assert_eq!(b["error"]["column"], "next_y", "{b}");
    assert_eq!(app.count(&id).await, 10);
    app.finish().await;
}

#[tokio::test]
async fn idempotent_retry_stores_once() {
    let app = TestApp::start().await;
    let id = app.create_dataset().await;
    let (app_ref, id_ref) = (&app, id.as_str());
    let put = move |rows: &[Value], key: &'static str| {
        let body = ndjson(rows);
        async move {
            app_ref
                .upload(id_ref, "application/x-ndjson", body, Some(key))
                .await
        }
    };
    let rows = transitions(30, 4);
    let (s1, b1) = put(&rows, "batch-0001").await;
    assert_eq!(s1, StatusCode::CREATED, "{b1}");
    assert_eq!(b1["idempotent_replay"], false);
    let (s2, b2) = put(&rows, "batch-0001").await;
    assert_eq!(s2, StatusCode::OK, "{b2}");
    assert_eq!(b2["idempotent_replay"], true);
    assert_eq!(app.count(&id).await, 30);
    assert_eq!(b1["inserted"], b2["inserted"]);
    assert_eq!(b1["total"], b2["total"]);
    // The same key with other bytes is a conflict, not a silent replay, and stores nothing.
    let (s3, b3) = put(&transitions(30, 5), "batch-0001").await;
    assert_eq!(s3, StatusCode::CONFLICT, "{b3}");
    assert_eq!(b3["error"]["code"], "idempotency_conflict");
    assert_eq!(b3["error"]["idempotency_key"], "batch-0001");
    assert_eq!(app.count(&id).await, 30);
    // A body longer than one stored chunk (4096 rows) is replayed before it has all arrived:
    // the rest is still read and compared, so a change in its tail is caught too.
    let mut long = transitions(5000, 6);
    for r in &mut long {
        let e = format!("long-{}", r["episode"].as_str().unwrap());
        r["episode"] = json!(e);
    }
    let (s4, b4) = put(&long, "batch-0002").await;
    assert_eq!(s4, StatusCode::CREATED, "{b4}");
    let (s5, b5) = put(&long, "batch-0002").await;
    assert_eq!(s5, StatusCode::OK, "{b5}");
    assert_eq!(b5["idempotent_replay"], true);
    let mut tail_changed = long.clone();
    tail_changed[4999]["next_state"][0] = json!(1.5);
    let (s6, b6) = put(&tail_changed, "batch-0002").await;
    assert_eq!(s6, StatusCode::CONFLICT, "{b6}");
    assert_eq!(app.count(&id).await, 5030);
    app.finish().await;
}

#[tokio::test]
async fn upload_over_the_limit_gets_413_and_stores_nothing() {
    let app = TestApp::start_with(|c| c.max_upload_bytes = 4096).await;
    let id = app.create_dataset().await;
    let body = ndjson(&transitions(200, 5));
    assert!(body.len() > 4096);
    let (s, b) = app.upload(&id, "application/x-ndjson", body, None).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{b}");
    assert_eq!(b["error"]["code"], "payload_too_large");
    assert_eq!(app.count(&id).await, 0);
    app.finish().await;
}

/// `/moments` with DR and IPW (docs/design.md §3.4–§3.5): a pair without overlap is DR's
/// outcome-model fallback (defined, no standard error) and undefined under IPW; a pair with ESS
/// ≥ 5 has a standard error per dimension; `precision` counts exactly the pairs that have one.
#[tokio::test]
async fn moments_carry_standard_errors_and_the_dr_fallback() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 21).await;
    let points: Vec<Value> = (0..12)
        .map(|i| json!([-1.0 + 0.2 * i as f64, 0.5 - 0.1 * i as f64, 0.7]))
        .collect();
    let reply = |estimator: &'static str, k: u64| {
        let body = json!({"estimator": {"estimator": estimator, "k": k}, "points": points});
        let app = &app;
        let path = format!("/v1/datasets/{dataset}/moments");
        async move {
            let (s, b) = app.post(&path, &body).await;
            assert_eq!(s, StatusCode::OK, "{b}");
            b
        }
    };
    let numbers = |v: &Value| v.as_array().unwrap().iter().all(Value::is_f64);
    let nulls = |v: &Value| v.as_array().unwrap().iter().all(Value::is_null);
    // k = 4 among 3 actions leaves some pairs without a neighbour of their action; k = 64
    // gives every action ESS ≥ 5 somewhere.
    let (mut fallbacks, mut with_se) = (0, 0);
    for k in [4, 64] {
        let dr = reply("dr", k).await;
        let ipw = reply("ipw", k).await;
        for (p, (dp, ip)) in dr["points"]
            .as_array()
            .unwrap()
            .iter()
            .zip(ipw["points"].as_array().unwrap())
            .enumerate()
        {
            for (a, (da, ia)) in dp["actions"]
                .as_array()
                .unwrap()
                .iter()
                .zip(ip["actions"].as_array().unwrap())
                .enumerate()
            {
                let d = &da["diagnostics"];
                assert_eq!(
                    d["overlap"] == "none",
                    d["n_a"] == 0,
                    "point {p} action {a}: {d}"
                );
                if d["overlap"] == "none" {
                    fallbacks += 1;
                    assert_eq!(
                        (&d["defined"], &d["fallback"]),
                        (&json!(true), &json!(true)),
                        "{d}"
                    );
                    assert!(numbers(&da["mu"]) && nulls(&da["mu_se"]), "{da}");
                    assert_eq!(ia["diagnostics"]["defined"], false);
                    assert!(nulls(&ia["mu"]) && nulls(&ia["mu_se"]), "{ia}");
                } else if d["ess"].as_f64().unwrap() >= 5.0 {
                    with_se += 1;
                    assert!(numbers(&da["mu_se"]), "{da}");
                    assert_eq!(d["overlap"], "present", "{d}");
                } else {
                    assert!(nulls(&da["mu_se"]), "{da}");
                    assert_eq!(d["overlap"], "thin", "{d}");
                }
            }
        }
        for (a, pr) in dr["precision"].as_array().unwrap().iter().enumerate() {
            let count = dr["points"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|p| numbers(&p["actions"][a]["mu_se"]))
                .count();
            assert_eq!(pr["with_se"], count, "{pr}");
            assert_eq!(pr["median"].as_array().unwrap().len(), 2);
        }
    }
    assert!(
        fallbacks > 0 && with_se > 0,
        "{fallbacks} fallbacks, {with_se} with SE"
    );
    app.finish().await;
}

/// `/moments` answers per point and action, checks its points once (docs/design.md §2), and its
/// overlap summary is the share of the reply's own diagnostics per action.
#[tokio::test]
async fn moments_report_overlap_per_action_and_refuse_bad_points() {
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 21).await;
    // Inside the data and far outside it, where no neighbour is near but k still are.
    let points = json!([[0.0, 0.0, 0.7], [0.5, -0.5, 0.7], [40.0, 40.0, 0.7]]);
    let (s, b) = app
        .post(
            &format!("/v1/datasets/{dataset}/moments"),
            &json!({"estimator": {"estimator": "ipw", "k": 16}, "points": points}),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{b}");
    let replies = b["points"].as_array().unwrap();
    assert_eq!(replies.len(), 3);
    let overlap = b["overlap"].as_array().unwrap();
    assert_eq!(overlap.len(), 3, "{b}");
    for (a, o) in overlap.iter().enumerate() {
        let diag = |p: &Value| p["actions"][a]["diagnostics"].clone();
        let share = |pred: &dyn Fn(&Value) -> bool| {
            replies.iter().filter(|p| pred(&diag(p))).count() as f64 / 3.0
        };
        assert_eq!(o["pairs"], 3);
        assert_eq!(o["no_neighbours"], share(&|d| d["n_a"] == 0), "{o}");
        assert_eq!(
            o["clipped"],
            share(&|d| d["n_clipped"].as_u64() > Some(0)),
            "{o}"
        );
    }
    for (points, field, reason) in [
        (json!([]), "points", "`points` is empty"),
        (
            json!([[0.0, 0.0]]),
            "points",
            "`points[0]` has 2 values, expected 3",
        ),
        (
            json!([[0.0, 0.0, 2e12]]),
            "points",
            "`points[0][2]` = 2e12 is beyond",
        ),
    ] {
        let (s, b) = app
            .post(
                &format!("/v1/datasets/{dataset}/moments"),
                &json!({"points": points}),
            )
            .await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
        assert_eq!(b["error"]["field"], field, "{b}");
        let got = b["error"]["reason"].as_str().unwrap();
        assert!(got.contains(reason), "{got} (wanted {reason})");
    }
    app.finish().await;
}
