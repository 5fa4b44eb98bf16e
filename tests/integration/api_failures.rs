//! Failures as a learned outcome through the server (docs/design.md §2, §3.6, §4.8): rows marked
//! `terminal` in NDJSON and CSV are stored and counted, `/moments` estimates the failure
//! probability, and a plan job sends it to the failure column, so the published policy slows
//! down where fast driving tipped over.
use crate::common::TestApp;

use rand::{Rng, SeedableRng};
use reqwest::StatusCode;
use serde_json::{json, Value};
use std::time::Duration;

/// The fast action tips over with this probability per step on x ∈ [4, 6].
const P_TIP: f64 = 0.25;

/// A corridor robot: position only, slow (0.5 per step) or fast (1.0).
pub fn corridor_schema() -> Value {
    json!({
        "name": "corridor",
        "state": [{"name": "x", "kind": "linear"}],
        "action_params": ["v"],
        "actions": [{"name": "slow", "params": [0.5]}, {"name": "fast", "params": [1.0]}]
    })
}

/// A cautious operator's logs: fast half the time on open ground, one time in ten on the
/// hazard, where a fast step tips over with probability `P_TIP`. Every episode is one row; the
/// rows that reach x ≥ 9.5 are marked as goal ends.
pub fn corridor_rows(n: usize, seed: u64) -> Vec<Value> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let x: f64 = rng.random_range(0.0..10.0);
            let hazard = (4.0..=6.0).contains(&x);
            let fast = rng.random_bool(if hazard { 0.1 } else { 0.5 });
            let tipped = fast && hazard && rng.random_bool(P_TIP);
            let dx = if fast { 1.0 } else { 0.5 };
            let next = if tipped {
                x
            } else {
                x + dx + rng.random_range(-0.05..0.05)
            };
            let mut row = json!({"episode": format!("e{i}"), "t": 0, "state": [x],
                "action": if fast { "fast" } else { "slow" }, "next_state": [next]});
            if tipped {
                row["terminal"] = json!("failure");
            } else if next >= 9.5 {
                row["terminal"] = json!("goal");
            }
            row
        })
        .collect()
}

fn count_marked(rows: &[Value], what: &str) -> u64 {
    rows.iter().filter(|r| r["terminal"] == what).count() as u64
}

async fn corridor(app: &TestApp, rows: &[Value]) -> String {
    let (s, b) = app.post("/v1/datasets", &corridor_schema()).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    let id = b["id"].as_str().unwrap().to_owned();
    let body: String = rows.iter().map(|r| format!("{r}\n")).collect();
    let (s, b) = app.upload(&id, "application/x-ndjson", body, None).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    id
}

#[tokio::test]
async fn failures_are_counted_estimated_and_planned_around() {
    let app = TestApp::start().await;
    let rows = corridor_rows(4000, 9);
    let failures = count_marked(&rows, "failure");
    assert!(failures >= 5, "{failures}");
    let id = corridor(&app, &rows).await;
    let (_, info) = app.get(&format!("/v1/datasets/{id}")).await;
    assert_eq!(info["failure_rows"], failures, "{info}");
    assert_eq!(info["goal_rows"], count_marked(&rows, "goal"), "{info}");

    // The failure probability at the hazard's middle and on open ground, per action.
    let (s, m) = app
        .post(
            &format!("/v1/datasets/{id}/moments"),
            &json!({"points": [[5.0], [1.0]], "estimator": {"k": 256}}),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{m}");
    let p = |point: usize, action: usize| {
        m["points"][point]["actions"][action]["failure"]
            .as_f64()
            .unwrap()
    };
    // Within four standard errors of the truth, with one to build an interval on.
    let se = m["points"][0]["actions"][1]["failure_se"].as_f64().unwrap();
    assert!(se > 0.0 && se < 0.2, "{m}");
    assert!((p(0, 1) - P_TIP).abs() < 4.0 * se, "{m}");
    assert_eq!(p(0, 0), 0.0);
    assert_eq!(p(1, 1), 0.0);

    let spec = json!({
        "kind": "plan", "dataset": id, "publish_as": "corridor",
        "feature": {"kind": "constant", "value": []},
        "estimator": {"k": 256},
        "planner": {
            "support": {"n": 43, "bounds": [[0.0, 10.5]]},
            "gamma": 0.95,
            "chain": {"failure_value": -50.0},
            "reward": {"kind": "goal", "dims": ["x"], "center": [10.0], "tolerance": [0.5],
                       "arrival": 0.0, "step_cost": 1.0}
        }
    });
    let job = app.plan(&spec).await;
    let result = &job["result"];
    assert_eq!(result["failure"]["transitions"], failures, "{result}");
    assert_eq!(result["failure"]["value"], -50.0);
    assert_eq!(result["chain"]["failure_value"], -50.0);
    let risk = result["failure"]["max_probability_per_action"]
        .as_array()
        .unwrap();
    assert_eq!(risk[0], 0.0);
    assert!(risk[1].as_f64().unwrap() > 0.1, "{result}");
    // Slow through the hazard, fast before it.
    for (x, want) in [(4.75, "slow"), (5.25, "slow"), (1.5, "fast")] {
        let (s, a) = app
            .post(
                "/v1/policies/corridor/action",
                &json!({"state": [x], "feature": []}),
            )
            .await;
        assert_eq!(s, StatusCode::OK, "{a}");
        assert_eq!(a["action_name"], want, "x = {x}: {a}");
    }
    // Collocation cannot model the failure column, and the job says why.
    let mut colloc = spec.clone();
    colloc["publish_as"] = json!("corridor-colloc");
    colloc["planner"]["evaluation"] = json!("collocation");
    let job = app.submit(&colloc).await;
    let seen = app.wait_job(&job, Duration::from_secs(120)).await;
    let last = seen.last().unwrap();
    assert_eq!(last["status"], "failed", "{last}");
    assert!(
        last["error"]
            .as_str()
            .unwrap()
            .contains("does not model failure"),
        "{last}"
    );
    app.finish().await;
}

#[tokio::test]
async fn terminal_marks_are_checked_in_ndjson_and_csv() {
    let app = TestApp::start().await;
    let rows = corridor_rows(20, 4);
    let id = corridor(&app, &rows).await;
    // An unknown terminal is refused by row and column, and nothing is stored.
    let mut bad = corridor_rows(5, 5);
    bad[3]["terminal"] = json!("crash");
    let body: String = bad.iter().map(|r| format!("{r}\n")).collect();
    let (s, b) = app.upload(&id, "application/x-ndjson", body, None).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
    assert_eq!(b["error"]["row"], 4, "{b}");
    assert_eq!(b["error"]["column"], "terminal", "{b}");
    assert!(
        b["error"]["message"].as_str().unwrap().contains("crash"),
        "{b}"
    );
    assert_eq!(app.count(&id).await, 20);

    // CSV: an empty cell is no terminal; `failure` and `goal` are stored and counted.
    let csv = "episode,t,x,action,next_x,terminal\n\
               c1,0,5.0,fast,5.0,failure\n\
               c2,0,9.4,fast,10.4,goal\n\
               c3,0,1.0,slow,1.5,\n";
    let (s, b) = app.upload(&id, "text/csv", csv, None).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    let (_, info) = app.get(&format!("/v1/datasets/{id}")).await;
    assert_eq!(info["failure_rows"], count_marked(&rows, "failure") + 1);
    assert_eq!(info["goal_rows"], count_marked(&rows, "goal") + 1);
    let (s, b) = app
        .upload(
            &id,
            "text/csv",
            "episode,t,x,action,next_x,terminal\nd1,0,5.0,fast,5.0,tipped\n",
            None,
        )
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{b}");
    assert_eq!(b["error"]["row"], 1, "{b}");
    assert_eq!(b["error"]["column"], "terminal", "{b}");
    assert_eq!(app.count(&id).await, 23);
    app.finish().await;
}
