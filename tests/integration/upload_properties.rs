//! Property test of the upload path (docs/design.md §5.1, §5.1a): any valid rows, written in any
//! of the three formats and sent in frames of any size, come back from the store as exactly the
//! dataset they describe (exact numbers, episodes with quotes, commas and non-ASCII text).
use crate::store_support;

use causalnav::ingest::ingest;
use causalnav_core::estimate::{Dataset, Transition};
use proptest::prelude::*;
use store_support::*;

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e9..1e9f64,
        (-1e3..1e3f64).prop_map(|v| v * 1e-300),
        Just(0.0),
        Just(-0.0),
        (-50i64..50).prop_map(|k| k as f64),
    ]
}

fn heading() -> impl Strategy<Value = f64> {
    // Inside (−π, π]: the stored value is then the value sent (wrapping is tested elsewhere).
    use std::f64::consts::PI;
    (-PI..=PI).prop_filter("above −π", |h| *h > -PI)
}

fn transition(with_optional: bool) -> impl Strategy<Value = Transition> {
    (
        "[a-zA-Z0-9 ,\"é_-]{1,12}",
        any::<i32>(),
        (finite(), finite(), heading()),
        finite(),
        0usize..4,
        (finite(), finite(), heading()),
        (0.001f64..=1.0, finite()),
    )
        .prop_map(move |(episode, t, s, c, a, n, (b, r))| Transition {
            episode,
            t: i64::from(t),
            state: vec![s.0, s.1, s.2],
            feature: vec![c],
            action: a,
            next_state: vec![n.0, n.1, n.2],
            propensity: with_optional.then_some(b),
            reward: with_optional.then_some(r),
            terminal: None,
        })
}

fn rows() -> impl Strategy<Value = Vec<Transition>> {
    any::<bool>().prop_flat_map(|optional| prop::collection::vec(transition(optional), 1..60))
}

/// CSV per docs/design.md §5.1a, the episode quoted with its quotes doubled.
fn csv_body(rows: &[Transition]) -> String {
    let schema = track_schema();
    let mut out = String::from("episode,t,x,y,heading,friction,action,next_x,next_y,next_heading");
    if rows[0].propensity.is_some() {
        out.push_str(",propensity,reward");
    }
    out.push('\n');
    for tr in rows {
        let mut fields = vec![
            format!("\"{}\"", tr.episode.replace('"', "\"\"")),
            tr.t.to_string(),
        ];
        fields.extend(tr.state.iter().chain(&tr.feature).map(f64::to_string));
        fields.push(schema.actions[tr.action].name.clone());
        fields.extend(tr.next_state.iter().map(f64::to_string));
        fields.extend(tr.propensity.iter().chain(&tr.reward).map(f64::to_string));
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// NDJSON of the fixtures with the reward added where the rows carry one.
fn ndjson_with_reward(rows: &[Transition]) -> String {
    let schema = track_schema();
    ndjson(&schema, rows)
        .lines()
        .zip(rows)
        .map(|(line, tr)| {
            let mut v: serde_json::Value = serde_json::from_str(line).expect("fixture JSON");
            if let Some(r) = tr.reward {
                v["reward"] = r.into();
            }
            v.to_string() + "\n"
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn upload_then_load_gives_the_rows_back(rows in rows(), format in 0usize..3, frame in 1usize..2048) {
        let (content_type, body) = match format {
            0 => ("application/x-ndjson", ndjson_with_reward(&rows)),
            1 => ("text/csv", csv_body(&rows)),
            _ => {
                let lines: Vec<String> = ndjson_with_reward(&rows).lines().map(str::to_owned).collect();
                ("application/json", format!("[{}]", lines.join(",")))
            }
        };
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        let (loaded, report) = runtime.block_on(async {
            let t = TestStore::sqlite().await;
            let info = t.store.create_dataset("prop", &track_schema()).await.expect("create");
            let report = ingest(t.store.as_ref(), info.id, Some(content_type), body_stream(body, frame), None, u64::MAX)
                .await
                .unwrap_or_else(|e| panic!("{content_type} upload refused: {e}"));
            let loaded = t.store.load_dataset(info.id).await.expect("load");
            t.cleanup().await;
            (loaded, report)
        });
        prop_assert_eq!(report.inserted, rows.len() as u64);
        let expected = Dataset::from_transitions(track_schema(), &rows).expect("valid rows");
        prop_assert_eq!(loaded, expected);
    }
}
