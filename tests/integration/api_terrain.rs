//! Terrain through the server (docs/design.md §2.2, §5.1f): a dataset whose schema derives
//! features from an uploaded map has them filled in or checked at upload, in every format, and
//! keeps the map version it was created with.
use crate::common::TestApp;

use causalnav_core::terrain::{encode_raw, ElevationMap, MapGeometry};
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};

/// The plane z = 0.3x − 0.2y + 1 on [-5, 5]², 0.25 apart: its grade along heading θ is
/// 0.3 cos θ − 0.2 sin θ everywhere, a closed form to check every filled value against.
pub fn plane() -> ElevationMap {
    let g = MapGeometry {
        origin_x: -5.0,
        origin_y: -5.0,
        resolution: 0.25,
        cols: 41,
        rows: 41,
    };
    let heights = (0..41)
        .flat_map(|j| {
            (0..41).map(move |i| {
                let (x, y) = (-5.0 + 0.25 * f64::from(i), -5.0 + 0.25 * f64::from(j));
                (0.3 * x - 0.2 * y + 1.0) as f32
            })
        })
        .collect();
    ElevationMap::new(g, heights).unwrap()
}

pub fn grade(th: f64) -> f64 {
    0.3 * th.cos() - 0.2 * th.sin()
}

pub async fn put_map(app: &TestApp, name: &str, map: &ElevationMap) -> Value {
    let resp = app
        .request(Method::PUT, &format!("/v1/maps/{name}"))
        .header("content-type", "application/x-causalnav-elevation")
        .body(encode_raw(map))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::CREATED);
    resp.json().await.unwrap()
}

/// (x, y, heading), friction logged and the pitch-like grade from map `map`.
pub fn terrain_schema(map: &str) -> Value {
    json!({
        "name": "terrain",
        "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"},
                  {"name": "heading", "kind": "angle"}],
        "features": [{"name": "friction"}, {"name": "pitch", "map": {"kind": "grade_along"}}],
        "action_params": ["v"],
        "actions": [{"name": "slow", "params": [0.5]}, {"name": "fast", "params": [1.5]}],
        "pose": {"x": "x", "y": "y", "heading": "heading"},
        "map": map
    })
}

/// `n` rows on the map, each state `(x, y, θ)` with its logged friction only.
pub fn terrain_rows(n: usize) -> Vec<Value> {
    (0..n)
        .map(|i| {
            let k = i as f64;
            let (x, y, th) = (
                (k * 0.37).sin() * 3.0,
                (k * 0.23).cos() * 3.0,
                (k * 0.71).sin() * 3.0,
            );
            let a = i % 2;
            let v = [0.5, 1.5][a];
            json!({
                "episode": format!("e{}", i / 20), "t": i % 20,
                "state": [x, y, th], "feature": [0.6], "action": a,
                "next_state": [x + 0.1 * v * th.cos(), y + 0.1 * v * th.sin(), th],
            })
        })
        .collect()
}

#[tokio::test]
async fn uploads_fill_or_check_map_features_and_keep_their_map_version() {
    let app = TestApp::start().await;
    put_map(&app, "plane", &plane()).await;

    // An unknown map is refused when the dataset is created.
    let (status, body) = app.post("/v1/datasets", &terrain_schema("nowhere")).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
    let (status, ds) = app.post("/v1/datasets", &terrain_schema("plane")).await;
    assert_eq!(status, StatusCode::CREATED, "{ds}");
    assert_eq!(ds["schema"]["map"], "plane@1");
    let id = ds["id"].as_str().unwrap().to_owned();

    // NDJSON rows with only the logged feature: the map fills the pitch.
    let rows = terrain_rows(40);
    let body: String = rows.iter().map(|r| format!("{r}\n")).collect();
    let (status, report) = app.upload(&id, "application/x-ndjson", body, None).await;
    assert_eq!(status, StatusCode::CREATED, "{report}");

    // A new version of the map does not change what the dataset derives from.
    let mut steeper = plane();
    steeper = ElevationMap::new(
        *steeper.geometry(),
        steeper.heights().iter().map(|h| 2.0 * h).collect(),
    )
    .unwrap();
    put_map(&app, "plane", &steeper).await;

    // CSV rows that carry the pitch: checked against plane@1, within the tolerance.
    let mut csv =
        String::from("episode,t,x,y,heading,friction,pitch,action,next_x,next_y,next_heading\n");
    for (i, r) in rows.iter().enumerate().take(10) {
        let s = &r["state"];
        let n = &r["next_state"];
        let th = s[2].as_f64().unwrap();
        csv.push_str(&format!(
            "c,{i},{},{},{th},0.6,{},{},{},{},{}\n",
            s[0],
            s[1],
            grade(th) + 0.001,
            r["action"],
            n[0],
            n[1],
            n[2]
        ));
    }
    let (status, report) = app.upload(&id, "text/csv", csv.clone(), None).await;
    assert_eq!(status, StatusCode::CREATED, "{report}");

    // One row's pitch as the steeper map would give it: refused by row and column.
    let bad = csv.replacen(
        &format!("{}", grade(rows[3]["state"][2].as_f64().unwrap()) + 0.001),
        &format!("{}", 2.0 * grade(rows[3]["state"][2].as_f64().unwrap())),
        1,
    );
    let (status, body) = app.upload(&id, "text/csv", bad, None).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["code"], "invalid_row");
    assert_eq!(
        (
            body["error"]["row"].as_u64(),
            body["error"]["column"].as_str()
        ),
        (Some(4), Some("pitch"))
    );

    // A row off the map with its pitch left to the map: refused, naming the state.
    let off = json!({"episode": "o", "t": 0, "state": [9.0, 0.0, 0.0], "feature": [0.6],
                     "action": 0, "next_state": [9.1, 0.0, 0.0]});
    let (status, body) = app
        .upload(&id, "application/x-ndjson", format!("{off}\n"), None)
        .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["column"], "state");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("off the map"),
        "{body}"
    );

    // What is stored: 50 rows, each pitch the closed form of plane@1 at its heading.
    let uuid = uuid::Uuid::parse_str(&id).unwrap();
    let data = app.service().store().load_dataset(uuid).await.unwrap();
    assert_eq!(data.len, 50);
    for k in 0..data.len {
        let th = data.state[3 * k + 2];
        let pitch = data.feature[2 * k + 1];
        assert!(
            (pitch - grade(th)).abs() < 2e-3,
            "row {k}: {pitch} vs {}",
            grade(th)
        );
        assert_eq!(data.feature[2 * k], 0.6);
    }
    app.finish().await;
}

#[tokio::test]
async fn plans_on_map_features_and_answers_queries_that_send_only_the_state() {
    use causalnav::proto::ActionRequest;
    use causalnav_core::terrain::MapFeature;
    let app = TestApp::start().await;
    let map = plane();
    put_map(&app, "plane", &map).await;
    let (status, ds) = app.post("/v1/datasets", &terrain_schema("plane")).await;
    assert_eq!(status, StatusCode::CREATED, "{ds}");
    let id = ds["id"].as_str().unwrap().to_owned();
    let body: String = terrain_rows(400).iter().map(|r| format!("{r}\n")).collect();
    let (status, report) = app.upload(&id, "application/x-ndjson", body, None).await;
    assert_eq!(status, StatusCode::CREATED, "{report}");

    let spec = |feature: Value| {
        json!({
            "kind": "plan", "dataset": id, "publish_as": "hill",
            "estimator": {"estimator": "regression", "k": 24},
            "planner": {"support": {"layout": "grid", "shape": [6, 6, 4]}, "gamma": 0.9,
                        "max_iterations": 10,
                        "reward": {"kind": "expression", "expr": "-(x*x + y*y)"}},
            "feature": feature
        })
    };
    // The logged part must have the logged features' length.
    let (status, body) = app
        .post(
            "/v1/jobs",
            &spec(json!({"kind": "map", "value": [0.6, 0.1]})),
        )
        .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["field"], "feature");
    let done = app
        .plan(&spec(json!({"kind": "map", "value": [0.6]})))
        .await;
    assert_eq!(done["status"], "succeeded");

    // The version records its map.
    let (_, policy) = app.get("/v1/policies/hill").await;
    assert_eq!(policy["current"]["settings"]["map"], "plane@1", "{policy}");
    // The default support (data bounds ± 25%) is cut to the map's extent in x and y.
    let bounds = &policy["current"]["settings"]["support_bounds"];
    for dim in [0, 1] {
        let (lo, hi) = (
            bounds[dim][0].as_f64().unwrap(),
            bounds[dim][1].as_f64().unwrap(),
        );
        assert!(
            (-5.0..=5.0).contains(&lo) && (-5.0..=5.0).contains(&hi),
            "{bounds}"
        );
    }

    // A query with the logged feature only gets the answer of one that sends the map's
    // features itself: the same action and the same scores, bit for bit.
    let robot = app.token(Some(crate::common::ROBOT));
    for (k, state) in [[0.5, -1.0, 0.3], [-2.0, 1.5, -2.4], [1.2, 2.2, 3.0]]
        .iter()
        .enumerate()
    {
        let mut derived = [0.0];
        map.features_at(
            &[MapFeature::GradeAlong],
            state[0],
            state[1],
            state[2],
            &mut derived,
        )
        .unwrap();
        let (s1, short) = robot
            .post(
                "/v1/policies/hill/action",
                &json!({"state": state, "feature": [0.6]}),
            )
            .await;
        let (s2, full) = robot
            .post(
                "/v1/policies/hill/action",
                &json!({"state": state, "feature": [0.6, derived[0]]}),
            )
            .await;
        assert_eq!((s1, s2), (StatusCode::OK, StatusCode::OK), "{short} {full}");
        assert_eq!(short["action"], full["action"], "state {k}");
        assert_eq!(short["q_values"], full["q_values"], "state {k}");
    }
    // Off the map there is no feature to act on: 422, naming the map's extent.
    let (status, body) = robot
        .post(
            "/v1/policies/hill/action",
            &json!({"state": [8.0, 0.0, 0.0], "feature": [0.6]}),
        )
        .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("outside the map"),
        "{body}"
    );
    // A feature vector of neither length is an invalid query.
    let (status, body) = robot
        .post(
            "/v1/policies/hill/action",
            &json!({"state": [0.0, 0.0, 0.0], "feature": []}),
        )
        .await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (StatusCode::BAD_REQUEST, Some("invalid_query")),
        "{body}"
    );

    // A goal composed with a term over a map feature and the speed plans through the server;
    // a term naming no variable of the dataset is refused at submission, naming the term.
    let goal = |terms: Value| {
        let mut s = spec(json!({"kind": "map", "value": [0.6]}));
        s["publish_as"] = json!("hill-goal");
        s["planner"]["reward"] = json!({"kind": "goal", "dims": ["x", "y"], "center": [2.0, 2.0],
            "tolerance": [0.8, 0.8], "arrival": 10.0, "step_cost": 0.1, "terms": terms});
        s
    };
    let (status, body) = app.post("/v1/jobs", &goal(json!(["-v * slope"]))).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("terms[0]"),
        "{body}"
    );
    let done = app.plan(&goal(json!(["-2 * math::abs(pitch) * v"]))).await;
    assert_eq!(done["status"], "succeeded");

    // gRPC: a robot sends its state and the logged feature only.
    let mut client = app.planner().await;
    let reply = client
        .get_action(crate::common::with_token(
            ActionRequest {
                policy: "hill".into(),
                state: vec![0.5, -1.0, 0.3],
                feature: vec![0.6],
                request_id: "r".into(),
            },
            crate::common::ROBOT,
        ))
        .await
        .expect("GetAction")
        .into_inner();
    let (_, rest) = robot
        .post(
            "/v1/policies/hill/action",
            &json!({"state": [0.5, -1.0, 0.3], "feature": [0.6]}),
        )
        .await;
    assert_eq!(u64::from(reply.action), rest["action"].as_u64().unwrap());
    app.finish().await;
}
