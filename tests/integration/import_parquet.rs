//! Parquet datasets through the upload route (docs/design.md §5.1e): fixtures written here with
//! the arrow Parquet writer, in the LeRobot frame layout (list-typed `observation.state` and
//! `action`) and in a transition layout, read back from the store and compared value by value;
//! a wrong column type, a missing column, action parameters beyond the tolerance, a file that is
//! not Parquet (nothing stored), and `causalnav import parquet` against a real server.
use crate::common;
use crate::store_support;

use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use causalnav::ingest::{ImportReport, IngestError, IngestReport, PARQUET_CONTENT_TYPE};
use causalnav_core::estimate::{
    ActionSpec, Dataset, DimKind, FeatureDim, Schema, StateDim, Terminal,
};
use std::sync::Arc;

fn schema() -> Schema {
    Schema {
        state: ["x", "y", "yaw"]
            .iter()
            .map(|n| StateDim {
                name: (*n).into(),
                kind: if *n == "yaw" {
                    DimKind::Angle
                } else {
                    DimKind::Linear
                },
            })
            .collect(),
        features: vec![FeatureDim::logged("grip")],
        action_params: vec!["v".into(), "w".into()],
        actions: [
            ("stop", 0.0, 0.0),
            ("forward", 0.5, 0.0),
            ("left", 0.5, 0.5),
        ]
        .iter()
        .map(|(n, v, w)| ActionSpec {
            name: (*n).into(),
            params: vec![*v, *w],
        })
        .collect(),
        pose: None,
        map: None,
    }
}

/// A fixed-size list column of f32 rows.
fn f32_lists(rows: &[Vec<f32>], width: i32) -> ArrayRef {
    let mut b = FixedSizeListBuilder::new(Float32Builder::new(), width);
    for r in rows {
        b.values().append_slice(r);
        b.append(true);
    }
    Arc::new(b.finish())
}

fn parquet_bytes(columns: Vec<(&str, ArrayRef)>) -> Vec<u8> {
    let batch = RecordBatch::try_from_iter(columns).expect("batch");
    let mut out = Vec::new();
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .set_max_row_group_row_count(Some(7))
        .build();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut out, batch.schema(), Some(props))
        .expect("writer");
    w.write(&batch).expect("write");
    w.close().expect("close");
    out
}

/// Frames of two episodes in the LeRobot layout: the state of frame k is exact in f32, the
/// action parameters those of action (k mod 3) off by 0.01, and episode 1 skips frame 4.
struct Frames {
    episode: Vec<i64>,
    frame: Vec<i64>,
    state: Vec<Vec<f32>>,
    action: Vec<Vec<f32>>,
}

fn frames() -> Frames {
    let params = [[0.0f32, 0.0], [0.5, 0.0], [0.5, 0.5]];
    let mut f = Frames {
        episode: vec![],
        frame: vec![],
        state: vec![],
        action: vec![],
    };
    for (e, len) in [(0i64, 10i64), (1, 8)] {
        for k in 0..len {
            if e == 1 && k == 4 {
                continue;
            }
            f.episode.push(e);
            f.frame.push(k);
            f.state.push(vec![
                0.25 * k as f32,
                e as f32 - 0.5 * k as f32,
                0.125 * k as f32,
            ]);
            let p = params[k as usize % 3];
            f.action.push(vec![p[0] + 0.01, p[1]]);
        }
    }
    f
}

fn lerobot(f: &Frames) -> Vec<u8> {
    lerobot_with(f, Vec::new())
}

/// The LeRobot frames of `f` and the columns `extra` beside them.
fn lerobot_with(f: &Frames, extra: Vec<(&str, ArrayRef)>) -> Vec<u8> {
    let n = f.episode.len();
    let mut columns = vec![
        (
            "episode_index",
            Arc::new(Int64Array::from(f.episode.clone())) as ArrayRef,
        ),
        (
            "frame_index",
            Arc::new(Int64Array::from(f.frame.clone())) as ArrayRef,
        ),
        (
            "timestamp",
            Arc::new(Float64Array::from_iter_values(
                (0..n).map(|i| i as f64 / 30.0),
            )) as ArrayRef,
        ),
        ("observation.state", f32_lists(&f.state, 3)),
        ("action", f32_lists(&f.action, 2)),
        (
            "grip",
            Arc::new(Float64Array::from(vec![0.75; n])) as ArrayRef,
        ),
    ];
    columns.extend(extra);
    parquet_bytes(columns)
}

async fn import(body: Vec<u8>, query: &str) -> (Result<IngestReport, IngestError>, Dataset) {
    store_support::ingest_in_pieces(&schema(), PARQUET_CONTENT_TYPE, query, &body, 1000).await
}

fn parquet_report(r: &IngestReport) -> causalnav::ingest::ParquetImportReport {
    match &r.import {
        Some(ImportReport::Parquet(p)) => p.clone(),
        other => panic!("not a Parquet report: {other:?}"),
    }
}

#[tokio::test]
async fn lerobot_frames_pair_with_the_next_frame_of_their_episode() {
    let f = frames();
    let (report, ds) = import(lerobot(&f), "").await;
    let report = report.expect("import");
    // Episode 0: frames 0..9 give 9 pairs; episode 1: 0..3 and 5..7 give 3 + 2 (4 is missing).
    assert_eq!(report.inserted, 14);
    let p = parquet_report(&report);
    assert_eq!(
        (p.rows, p.episodes, p.step_gaps, p.beyond_tolerance),
        (17, 2, 1, 0)
    );
    assert_eq!(p.layout, "frames");
    assert!((p.max_action_distance - 0.01).abs() < 1e-6);
    let mut r = 0;
    for i in 0..f.episode.len() - 1 {
        if f.episode[i] != f.episode[i + 1] || f.frame[i + 1] != f.frame[i] + 1 {
            continue;
        }
        assert_eq!(ds.episode[r], f.episode[i].to_string());
        assert_eq!(ds.t[r], f.frame[i]);
        assert_eq!(ds.action[r] as usize, f.frame[i] as usize % 3);
        let exact = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
        assert_eq!(ds.state[r * 3..r * 3 + 3], exact(&f.state[i])[..]);
        assert_eq!(ds.next_state[r * 3..r * 3 + 3], exact(&f.state[i + 1])[..]);
        assert_eq!(ds.feature[r], 0.75);
        r += 1;
    }
    assert_eq!(r, 14);
}

#[tokio::test]
async fn transition_rows_with_scalar_columns_names_and_propensities() {
    let n = 5;
    let col = |v: Vec<f64>| Arc::new(Float64Array::from(v)) as ArrayRef;
    let body = parquet_bytes(vec![
        (
            "run",
            Arc::new(StringArray::from(vec!["a", "a", "a", "b", "b"])) as ArrayRef,
        ),
        (
            "t",
            Arc::new(Int64Array::from(vec![0, 1, 2, 0, 1])) as ArrayRef,
        ),
        ("x", col((0..n).map(|i| i as f64).collect())),
        ("y", col(vec![0.0; n])),
        ("yaw", col(vec![0.5; n])),
        ("nx", col((0..n).map(|i| i as f64 + 0.5).collect())),
        ("ny", col(vec![0.1; n])),
        ("nyaw", col(vec![0.5; n])),
        ("friction", col(vec![0.3; n])),
        (
            "command",
            Arc::new(StringArray::from(vec![
                "forward", "left", "stop", "forward", "left",
            ])) as ArrayRef,
        ),
        ("propensity", col(vec![0.2, 0.4, 0.6, 0.8, 1.0])),
    ]);
    let (report, ds) = import(
        body,
        "state=x,y,yaw&next_state=nx,ny,nyaw&feature=friction&action=command&episode=run",
    )
    .await;
    let report = report.expect("import");
    assert_eq!(report.inserted, 5);
    assert_eq!(parquet_report(&report).layout, "transitions");
    assert_eq!(ds.episode, ["a", "a", "a", "b", "b"]);
    assert_eq!(ds.action, [1, 2, 0, 1, 2]);
    assert_eq!(ds.next_state[3], 1.5);
    assert_eq!(ds.propensity, Some(vec![0.2, 0.4, 0.6, 0.8, 1.0]));
}

#[tokio::test]
async fn wrong_types_and_missing_columns_are_named() {
    let f = frames();
    let n = f.episode.len();
    let mut columns: Vec<(&str, ArrayRef)> = vec![
        (
            "episode_index",
            Arc::new(Int64Array::from(f.episode.clone())),
        ),
        ("frame_index", Arc::new(Int64Array::from(f.frame.clone()))),
        (
            "observation.state",
            Arc::new(StringArray::from(vec!["0,0,0"; n])),
        ),
        ("action", f32_lists(&f.action, 2)),
        ("grip", Arc::new(Float64Array::from(vec![0.75; n]))),
    ];
    let (err, ds) = import(parquet_bytes(columns.clone()), "").await;
    let err = err.expect_err("a text state");
    assert!(
        matches!(&err, IngestError::Mapping { field, reason } if field == "state"
            && reason.contains("`observation.state` is Utf8")),
        "{err}"
    );
    assert_eq!(ds.len, 0);
    columns[2] = ("observation.state", f32_lists(&f.state, 3));
    columns.remove(4);
    let (err, _) = import(parquet_bytes(columns.clone()), "").await;
    let err = err.expect_err("no grip");
    let text = err.to_string();
    assert!(
        text.contains("mapping `feature`: the file has no column `grip`")
            && text.contains("`observation.state` (FixedSizeList"),
        "{text}"
    );
    // A list of the wrong width is refused by count.
    let (err, _) = import(parquet_bytes(columns), "feature=&state=action").await;
    assert!(err
        .expect_err("width")
        .to_string()
        .contains("give 2 numbers per row; the schema has 3"));
}

#[tokio::test]
async fn action_parameters_beyond_the_tolerance_are_counted_and_not_stored() {
    let mut f = frames();
    f.action[2] = vec![2.0, 2.0];
    let (report, ds) = import(lerobot(&f), "").await;
    let report = report.expect("import");
    assert_eq!(parquet_report(&report).beyond_tolerance, 1);
    assert_eq!(report.inserted, 13);
    assert!(!ds
        .t
        .iter()
        .zip(&ds.episode)
        .any(|(t, e)| *t == 2 && e == "0"));
    let (report, _) = import(lerobot(&f), "tolerance=5").await;
    assert_eq!(report.expect("import").inserted, 14);
}

#[tokio::test]
async fn a_file_that_is_not_parquet_is_refused_and_nothing_is_stored() {
    let mut body = lerobot(&frames());
    body.truncate(body.len() - 20);
    let (err, ds) = import(body, "").await;
    let err = err.expect_err("truncated");
    assert!(
        matches!(
            err,
            IngestError::File {
                format: "Parquet",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(ds.len, 0);
    let (err, _) = import(b"episode,t\n0,0\n".to_vec(), "").await;
    assert!(err
        .expect_err("csv")
        .to_string()
        .contains("not a readable Parquet file"));
    let (err, _) = import(lerobot(&frames()), "pose_topic=/odom").await;
    assert!(err
        .expect_err("an MCAP key")
        .to_string()
        .contains("unknown field `pose_topic`"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn import_parquet_through_the_cli_and_rest() {
    use common::{TestApp, ADMIN};
    let app = TestApp::start().await;
    let mut body = serde_json::to_value(schema()).expect("schema json");
    body["name"] = "pq".into();
    let (status, created) = app.rest.post("/v1/datasets", &body).await;
    assert_eq!(status, reqwest::StatusCode::CREATED, "{created}");
    let dataset = created["id"].as_str().expect("id").to_owned();
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("episodes.parquet");
    std::fs::write(&file, lerobot(&frames())).expect("write");
    let args: Vec<String> = vec![
        "import".into(),
        "parquet".into(),
        file.display().to_string(),
        "--dataset".into(),
        dataset.clone(),
        "--rest-url".into(),
        app.rest.base.clone(),
        "--token".into(),
        ADMIN.into(),
        "--quiet".into(),
    ];
    let out = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_causalnav"))
            .args(&args)
            .env_remove("CAUSALNAV_TOKEN")
            .output()
            .expect("run causalnav import parquet")
    })
    .await
    .expect("join");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(report["inserted"], 14);
    assert_eq!(report["import"]["format"], "parquet");
    assert_eq!(report["import"]["step_gaps"], 1);
    assert!(
        stderr.contains("stored 14 transitions from 17 rows (frames layout, 2 episodes)"),
        "{stderr}"
    );
    assert_eq!(app.rest.count(&dataset).await, 14);
    app.finish().await;
}

/// Transition rows without the map-derived column: the map fills it, the logged `grip` column
/// is read by name as before (docs/design.md §2.2).
#[tokio::test]
async fn a_map_derived_column_the_file_lacks_is_filled_from_the_map() {
    use causalnav_core::terrain::MapFeature;
    let mut schema = schema();
    schema.features.push(FeatureDim {
        name: "pitch".into(),
        map: Some(MapFeature::GradeAlong),
    });
    schema.pose = Some(store_support::xy_yaw_pose());
    let n = 4;
    let col = |v: Vec<f64>| Arc::new(Float64Array::from(v)) as ArrayRef;
    let yaw: Vec<f64> = (0..n).map(|i| -1.0 + 0.7 * i as f64).collect();
    let body = parquet_bytes(vec![
        ("run", Arc::new(StringArray::from(vec!["a"; n])) as ArrayRef),
        (
            "t",
            Arc::new(Int64Array::from(vec![0, 1, 2, 3])) as ArrayRef,
        ),
        ("x", col((0..n).map(|i| i as f64).collect())),
        ("y", col(vec![0.5; n])),
        ("yaw", col(yaw.clone())),
        ("nx", col((0..n).map(|i| i as f64 + 0.5).collect())),
        ("ny", col(vec![0.5; n])),
        ("nyaw", col(yaw.clone())),
        ("grip", col(vec![0.75; n])),
        (
            "command",
            Arc::new(StringArray::from(vec!["forward"; n])) as ArrayRef,
        ),
    ]);
    let map = crate::api_terrain::plane();
    let (report, ds) = store_support::ingest_with_map(
        &schema,
        Some(&map),
        PARQUET_CONTENT_TYPE,
        "state=x,y,yaw&next_state=nx,ny,nyaw&action=command&episode=run",
        &body,
        1000,
    )
    .await;
    assert_eq!(report.expect("import").inserted, 4);
    for k in 0..n {
        assert_eq!(ds.feature[2 * k], 0.75);
        let want = crate::api_terrain::grade(yaw[k]);
        assert!((ds.feature[2 * k + 1] - want).abs() < 1e-5, "row {k}");
    }
}

#[tokio::test]
async fn a_frames_terminal_marks_the_transition_arriving_at_it() {
    let f = frames();
    let n = f.episode.len();
    // Frame 9 of episode 0 (its last) failed; frame 0 of episode 1 and frame 5 (after the
    // missing frame 4) have no transition arriving at them.
    let at = |e: i64, k: i64| {
        (0..n)
            .find(|&i| f.episode[i] == e && f.frame[i] == k)
            .unwrap()
    };
    let mut marks: Vec<Option<&str>> = vec![None; n];
    marks[at(0, 9)] = Some("failure");
    marks[at(1, 0)] = Some("goal");
    marks[at(1, 5)] = Some("goal");
    let (report, ds) = import(
        lerobot_with(
            &f,
            vec![("terminal", Arc::new(StringArray::from(marks)) as ArrayRef)],
        ),
        "",
    )
    .await;
    let report = report.expect("import");
    assert_eq!(report.inserted, 14);
    assert_eq!(parquet_report(&report).unattached_terminals, 2);
    let terminal = ds.terminal.as_ref().expect("a terminal column");
    // Row 8 is episode 0's transition 8 → 9.
    assert_eq!((ds.episode[8].as_str(), ds.t[8]), ("0", 8));
    assert_eq!(terminal[8], Some(Terminal::Failure));
    assert_eq!(terminal.iter().filter(|t| t.is_some()).count(), 1);
    // Any other text is refused by row and column, and a non-text column by field.
    let mut bad: Vec<Option<&str>> = vec![None; n];
    bad[3] = Some("tipped");
    let (err, ds) = import(
        lerobot_with(
            &f,
            vec![("terminal", Arc::new(StringArray::from(bad)) as ArrayRef)],
        ),
        "",
    )
    .await;
    let text = err.expect_err("unknown terminal").to_string();
    assert!(
        text.contains("row 4") && text.contains("`terminal`") && text.contains("tipped"),
        "{text}"
    );
    assert_eq!(ds.len, 0);
    let (err, _) = import(
        lerobot_with(
            &f,
            vec![(
                "terminal",
                Arc::new(Float64Array::from(vec![0.0; n])) as ArrayRef,
            )],
        ),
        "",
    )
    .await;
    assert!(
        matches!(err, Err(IngestError::Mapping { ref field, .. }) if field == "terminal"),
        "{err:?}"
    );
}
