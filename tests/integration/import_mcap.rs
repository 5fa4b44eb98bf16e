//! ROS 2 bags through the upload route (docs/design.md §5.1d): fixtures written here with the
//! `mcap` crate's writer and the decoder's own CDR message types, then read back from the store
//! and compared with the transitions they describe: both pose types, out-of-order messages,
//! episode gaps, commands beyond the tolerance, a missing topic, a corrupt chunk, and
//! `causalnav import mcap` against a real server.
use crate::common;
use crate::store_support;

use causalnav::ingest::ros2::{
    encode_cdr, Header, Odometry, Pose, PoseStamped, Quaternion, StdString, Time, Twist,
    TwistStamped, Vector3,
};
use causalnav::ingest::{
    ingest_with_query, ImportReport, IngestError, IngestReport, McapImportReport, MCAP_CONTENT_TYPE,
};
use causalnav_core::estimate::{ActionSpec, Dataset, DimKind, Schema, StateDim, Terminal};
use std::collections::BTreeMap;
use std::io::Cursor;
use store_support::TestStore;

const BASE_NS: u64 = 1_700_000_000_000_000_000;
/// The four actions' (v, w).
const ACTIONS: [(f64, f64); 4] = [(0.0, 0.0), (0.5, 0.0), (0.5, 0.5), (0.5, -0.5)];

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
        features: vec![],
        action_params: vec!["v".into(), "w".into()],
        actions: ["stop", "forward", "left", "right"]
            .iter()
            .zip(ACTIONS)
            .map(|(n, (v, w))| ActionSpec {
                name: (*n).into(),
                params: vec![v, w],
            })
            .collect(),
        pose: None,
        map: None,
    }
}

/// The fixture robot's pose at `t` seconds: linear in t, so that interpolating between two
/// samples is exact, with the heading crossing ±π.
fn truth(t: f64) -> [f64; 3] {
    let yaw = 2.9 + 0.3 * t;
    [
        0.5 * t - 1.0,
        0.2 * t,
        (yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI,
    ]
}

fn quaternion(yaw: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (yaw / 2.0).sin(),
        w: (yaw / 2.0).cos(),
    }
}

fn header(t: f64) -> Header {
    Header {
        stamp: Time {
            sec: t.floor() as i32,
            nanosec: ((t - t.floor()) * 1e9) as u32,
        },
        frame_id: "odom".into(),
    }
}

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

#[derive(Clone, Copy, PartialEq)]
enum Kinds {
    /// nav_msgs/Odometry and geometry_msgs/Twist.
    OdometryTwist,
    /// geometry_msgs/PoseStamped and geometry_msgs/TwistStamped.
    Stamped,
}

/// One message of a fixture: topic, type, log time and CDR bytes.
struct Msg {
    topic: &'static str,
    type_name: &'static str,
    time: u64,
    data: Vec<u8>,
}

fn ns(t: f64) -> u64 {
    (BASE_NS as i64 + (t * 1e9).round() as i64) as u64
}

fn pose_msg(kinds: Kinds, topic: &'static str, t: f64) -> Msg {
    let [x, y, yaw] = truth(t);
    let pose = Pose {
        position: v3(x, y, 0.0),
        orientation: quaternion(yaw),
    };
    let (type_name, data) = match kinds {
        Kinds::OdometryTwist => (
            "nav_msgs/msg/Odometry",
            encode_cdr(&Odometry {
                header: header(t),
                child_frame_id: "base_link".into(),
                pose,
                pose_covariance: [[0.0; 6]; 6],
                twist: Twist {
                    linear: v3(0.5, 0.0, 0.0),
                    angular: v3(0.0, 0.0, 0.3),
                },
                twist_covariance: [[0.0; 6]; 6],
            }),
        ),
        Kinds::Stamped => (
            "geometry_msgs/msg/PoseStamped",
            encode_cdr(&PoseStamped {
                header: header(t),
                pose,
            }),
        ),
    };
    Msg {
        topic,
        type_name,
        time: ns(t),
        data: data.expect("encode pose"),
    }
}

fn command_msg(kinds: Kinds, t: f64, v: f64, w: f64) -> Msg {
    let twist = Twist {
        linear: v3(v, 0.0, 0.0),
        angular: v3(0.0, 0.0, w),
    };
    let (type_name, data) = match kinds {
        Kinds::OdometryTwist => ("geometry_msgs/msg/Twist", encode_cdr(&twist)),
        Kinds::Stamped => (
            "geometry_msgs/msg/TwistStamped",
            encode_cdr(&TwistStamped {
                header: header(t),
                twist,
            }),
        ),
    };
    Msg {
        topic: "/cmd_vel",
        type_name,
        time: ns(t),
        data: data.expect("encode command"),
    }
}

/// Poses at 50 Hz over `[0, seconds]` (minus `skip`), and before tick k (10 Hz) the command of
/// action k mod 4, off by 0.01 in v (inside the default tolerance of 0.05).
fn drive(kinds: Kinds, seconds: f64, skip: Option<(f64, f64)>) -> Vec<Msg> {
    let mut out = Vec::new();
    let poses = (seconds * 50.0).round() as usize;
    for i in 0..=poses {
        let t = i as f64 / 50.0;
        if skip.is_some_and(|(a, b)| t > a && t < b) {
            continue;
        }
        if i % 5 == 0 {
            let k = i / 5;
            let (v, w) = ACTIONS[k % 4];
            out.push(command_msg(kinds, t - 0.01, v + 0.01, w));
        }
        out.push(pose_msg(kinds, "/odom", t));
    }
    out.sort_by_key(|m| m.time);
    out
}

/// An MCAP file of `messages` in the given order, zstd chunks of `chunk` bytes.
fn bag(messages: &[Msg], chunk: u64) -> Vec<u8> {
    let options = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(chunk));
    let mut w = mcap::Writer::with_options(Cursor::new(Vec::new()), options).expect("writer");
    let mut channels = BTreeMap::new();
    for (seq, m) in messages.iter().enumerate() {
        let id = *channels.entry((m.topic, m.type_name)).or_insert_with(|| {
            let schema = w.add_schema(m.type_name, "ros2msg", b"").expect("schema");
            w.add_channel(schema, m.topic, "cdr", &BTreeMap::new())
                .expect("channel")
        });
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: seq as u32,
                log_time: m.time,
                publish_time: m.time,
            },
            &m.data,
        )
        .expect("write message");
    }
    w.finish().expect("finish");
    w.into_inner().into_inner()
}

/// (offset, length) of each chunk record's data: records are an opcode byte, a little-endian
/// u64 length and the data, after the 8-byte magic.
fn chunk_records(body: &[u8]) -> Vec<(usize, usize)> {
    const CHUNK: u8 = 0x06;
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= body.len() {
        let opcode = body[at];
        let len = u64::from_le_bytes(body[at + 1..at + 9].try_into().expect("8 bytes")) as usize;
        if opcode == CHUNK {
            out.push((at + 9, len));
        }
        at += 9 + len;
    }
    assert!(out.len() >= 3, "the fixture has {} chunks", out.len());
    out
}

fn mcap_report(r: &IngestReport) -> McapImportReport {
    match &r.import {
        Some(ImportReport::Mcap(m)) => m.clone(),
        other => panic!("not an MCAP report: {other:?}"),
    }
}

/// Import `body` into a fresh SQLite dataset in `frame`-byte pieces: the report and the rows.
async fn import(
    body: Vec<u8>,
    query: &str,
    frame: usize,
) -> Result<(IngestReport, Dataset), IngestError> {
    let (result, loaded) =
        store_support::ingest_in_pieces(&schema(), MCAP_CONTENT_TYPE, query, &body, frame).await;
    result.map(|r| (r, loaded))
}

/// A transition as expected: episode, t, state, action, next state.
type Row = (String, i64, [f64; 3], usize, [f64; 3]);

/// The rows `drive` describes: at tick k (t = 0.1 k) the state, action k mod 4, and the next
/// tick's state, for every tick that has a next one.
fn expected_rows(ticks: usize, episode: &str, first_t: i64) -> Vec<Row> {
    (0..ticks - 1)
        .map(|k| {
            let t = k as f64 / 10.0;
            (
                episode.to_owned(),
                first_t + k as i64,
                truth(t),
                k % 4,
                truth(t + 0.1),
            )
        })
        .collect()
}

fn assert_rows(ds: &Dataset, expected: &[Row], offset: usize) {
    for (i, (episode, t, s, a, n)) in expected.iter().enumerate() {
        let r = offset + i;
        assert_eq!(&ds.episode[r], episode, "row {r}");
        assert_eq!(ds.t[r], *t, "row {r}");
        assert_eq!(ds.action[r] as usize, *a, "row {r}");
        for d in 0..3 {
            let close = |x: f64, y: f64| {
                let diff = (x - y).abs();
                diff.min(std::f64::consts::TAU - diff) < 1e-9
            };
            assert!(
                close(ds.state[r * 3 + d], s[d]),
                "row {r} state[{d}]: {} vs {}",
                ds.state[r * 3 + d],
                s[d]
            );
            assert!(
                close(ds.next_state[r * 3 + d], n[d]),
                "row {r} next_state[{d}]"
            );
        }
    }
}

#[tokio::test]
async fn odometry_and_twist_resample_to_the_ticks_exactly() {
    let body = bag(&drive(Kinds::OdometryTwist, 2.0, None), 4096);
    for frame in [7, 4096, 1 << 20] {
        let (report, ds) = import(body.clone(), "episode=run", frame)
            .await
            .expect("import");
        assert_eq!(report.inserted, 20, "21 ticks over 2 s give 20 transitions");
        assert_eq!(ds.len, 20);
        assert_rows(&ds, &expected_rows(21, "run-1", 0), 0);
        let m = mcap_report(&report);
        assert_eq!(
            (m.pose_messages, m.command_messages, m.messages),
            (101, 21, 122)
        );
        assert_eq!(
            (m.ticks, m.episodes, m.beyond_tolerance, m.without_command),
            (21, 1, 0, 0)
        );
        assert!((m.max_command_distance - 0.01).abs() < 1e-12);
        assert_eq!(report.inserted_per_action, vec![5, 5, 5, 5]);
    }
}

#[tokio::test]
async fn pose_stamped_and_twist_stamped_give_the_same_rows() {
    let body = bag(&drive(Kinds::Stamped, 2.0, None), 4096);
    let (report, ds) = import(body, "episode=run", 4096).await.expect("import");
    assert_eq!(report.inserted, 20);
    assert_rows(&ds, &expected_rows(21, "run-1", 0), 0);
    // PoseStamped has no velocity, and the mapping says so by name.
    let body = bag(&drive(Kinds::Stamped, 2.0, None), 4096);
    let err = import(body, "state=x,y,vx", 4096)
        .await
        .expect_err("no velocity");
    assert!(
        matches!(&err, IngestError::Mapping { field, reason } if field == "state" && reason.contains("velocity")),
        "{err}"
    );
}

#[tokio::test]
async fn out_of_order_messages_within_the_window_are_reordered() {
    let mut shuffled = drive(Kinds::OdometryTwist, 2.0, None);
    // Reverse the order within each 0.25 s block: every message is at most 0.25 s early.
    let block = 250_000_000;
    shuffled.sort_by_key(|m| (m.time / block, std::cmp::Reverse(m.time)));
    assert!(shuffled.windows(2).any(|w| w[0].time > w[1].time));
    let ordered = bag(&drive(Kinds::OdometryTwist, 2.0, None), 4096);
    let (_, want) = import(ordered, "episode=run", 4096).await.expect("ordered");
    let (_, got) = import(bag(&shuffled, 4096), "episode=run", 4096)
        .await
        .expect("shuffled");
    assert_eq!(got, want);
    // With no reorder window the same file is refused, naming the message and the window.
    let err = import(bag(&shuffled, 4096), "episode=run&reorder=0", 4096)
        .await
        .expect_err("out of order");
    let text = err.to_string();
    assert!(
        text.contains("reorder window") && text.contains("on `/"),
        "{text}"
    );
}

#[tokio::test]
async fn a_pose_gap_starts_a_new_episode() {
    // No pose in (0.9, 1.5): 0.6 s, over the default gap of 5 periods (0.5 s).
    let body = bag(&drive(Kinds::OdometryTwist, 2.5, Some((0.9, 1.5))), 4096);
    let (report, ds) = import(body, "episode=run", 4096).await.expect("import");
    let m = mcap_report(&report);
    assert_eq!(m.episodes, 2);
    // Episode 1: ticks 0.0..=0.9 (10 ticks, 9 rows); episode 2 restarts the tick grid at the
    // first pose after the gap (1.5) and runs to 2.5 (11 ticks, 10 rows).
    assert_eq!(report.inserted, 19);
    assert_rows(&ds, &expected_rows(10, "run-1", 0), 0);
    assert!(ds.episode[9..].iter().all(|e| e == "run-2"));
    assert_eq!(ds.t[9], 0);
    let s = &ds.state[9 * 3..9 * 3 + 3];
    assert!((s[0] - truth(1.5)[0]).abs() < 1e-9);
}

#[tokio::test]
async fn commands_beyond_the_tolerance_are_counted_and_not_stored() {
    let mut messages = drive(Kinds::OdometryTwist, 2.0, None);
    // The command before tick 4 asks for v = 2, far from every action.
    let at = messages
        .iter()
        .position(|m| m.topic == "/cmd_vel" && m.time == ns(0.39))
        .expect("the command before tick 4");
    messages[at] = command_msg(Kinds::OdometryTwist, 0.39, 2.0, 0.0);
    let (report, ds) = import(bag(&messages, 4096), "episode=run", 4096)
        .await
        .expect("import");
    let m = mcap_report(&report);
    assert_eq!(m.beyond_tolerance, 1);
    assert_eq!(
        report.inserted, 19,
        "the tick with the far command has no row"
    );
    assert!(!ds.t.contains(&4));
    // A tolerance of 2 keeps it, as its nearest action (forward, 1.5 away in v).
    let (report, _) = import(bag(&messages, 4096), "episode=run&tolerance=2", 4096)
        .await
        .expect("import");
    assert_eq!(report.inserted, 20);
}

#[tokio::test]
async fn a_missing_topic_names_the_topics_the_file_has() {
    let mut messages = drive(Kinds::OdometryTwist, 1.0, None);
    for m in &mut messages {
        if m.topic == "/odom" {
            m.topic = "/robot/odom";
        }
    }
    let body = bag(&messages, 4096);
    let err = import(body.clone(), "", 4096).await.expect_err("no /odom");
    let text = err.to_string();
    assert!(
        text.contains("no messages on `/odom`")
            && text.contains("`/robot/odom` (nav_msgs/msg/Odometry)")
            && text.contains("`/cmd_vel` (geometry_msgs/msg/Twist)"),
        "{text}"
    );
    let (report, _) = import(body, "pose_topic=/robot/odom", 4096)
        .await
        .expect("mapped");
    assert_eq!(report.inserted, 10);
    // A topic of the wrong type is refused by name.
    let err = import(
        bag(&messages, 4096),
        "pose_topic=/cmd_vel&command_topic=/robot/odom",
        4096,
    )
    .await
    .expect_err("swapped");
    assert!(
        err.to_string()
            .contains("carries `geometry_msgs/msg/Twist`"),
        "{err}"
    );
}

#[tokio::test]
async fn a_corrupt_chunk_is_refused_and_nothing_is_stored() {
    let body = bag(&drive(Kinds::OdometryTwist, 20.0, None), 8192);
    let mut corrupt = body.clone();
    let (start, len) = chunk_records(&body)[2];
    for b in &mut corrupt[start + len / 2..start + len / 2 + 16] {
        *b ^= 0x5a;
    }
    let err = import(corrupt, "", 4096).await.expect_err("corrupt");
    assert!(
        matches!(err, IngestError::File { format: "MCAP", .. }),
        "{err}"
    );
    // `import` loads the dataset after the refusal: it must still be empty.
    let t = TestStore::sqlite().await;
    let info = t
        .store
        .create_dataset("bag", &schema())
        .await
        .expect("create");
    let mut truncated = body;
    truncated.truncate(truncated.len() / 3);
    let err = ingest_with_query(
        t.store.as_ref(),
        info.id,
        Some(MCAP_CONTENT_TYPE),
        None,
        futures::stream::iter([Ok::<_, std::io::Error>(bytes::Bytes::from(truncated))]),
        None,
        u64::MAX,
    )
    .await
    .expect_err("truncated");
    assert!(err.to_string().starts_with("MCAP file:"), "{err}");
    assert_eq!(t.store.get_dataset(info.id).await.expect("get").rows, 0);
    t.cleanup().await;
}

#[tokio::test]
async fn mappings_that_do_not_fit_the_schema_are_refused_by_field() {
    let body = bag(&drive(Kinds::OdometryTwist, 1.0, None), 4096);
    for (query, field, needle) in [
        ("state=x,y", "state", "2 fields for 3 state dimensions"),
        ("state=x,y,psi", "state", "`psi` is not a pose field"),
        (
            "command=linear.x,spin",
            "command",
            "`spin` is not a twist field",
        ),
        ("period=0", "period", "not in (0, 3600]"),
        ("feature=0.5", "feature", "1 values for 0 features"),
        ("periods=0.1", "query", "unknown field `periods`"),
    ] {
        let err = import(body.clone(), query, 4096).await.expect_err(query);
        match &err {
            IngestError::Mapping { field: f, reason } => {
                assert_eq!(f, field, "{query}: {err}");
                assert!(reason.contains(needle), "{query}: {reason}");
            }
            other => panic!("{query}: {other}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn import_mcap_through_the_cli_and_rest() {
    use common::{TestApp, ADMIN};
    let app = TestApp::start().await;
    let body = serde_json::to_value(schema()).expect("schema json");
    let mut body = body.as_object().expect("object").clone();
    body.insert("name".into(), "bag".into());
    let (status, created) = app.rest.post("/v1/datasets", &body.into()).await;
    assert_eq!(status, reqwest::StatusCode::CREATED, "{created}");
    let dataset = created["id"].as_str().expect("id").to_owned();
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("field-run.mcap");
    std::fs::write(&file, bag(&drive(Kinds::OdometryTwist, 2.0, None), 4096)).expect("write");

    let run = |extra: Vec<String>| {
        let mut args: Vec<String> = vec![
            "import".into(),
            "mcap".into(),
            file.display().to_string(),
            "--dataset".into(),
            dataset.clone(),
            "--rest-url".into(),
            app.rest.base.clone(),
            "--token".into(),
            ADMIN.into(),
            "--quiet".into(),
        ];
        args.extend(extra);
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_causalnav"))
                .args(&args)
                .env_remove("CAUSALNAV_TOKEN")
                .output()
                .expect("run causalnav import mcap")
        })
    };
    let out = run(vec![]).await.expect("join");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(report["inserted"], 20);
    assert_eq!(report["import"]["pose_messages"], 101);
    assert!(
        stderr.contains("stored 20 transitions from 122 messages"),
        "{stderr}"
    );
    // The same file with the same mapping is a replay; with another mapping, a key conflict.
    let again = run(vec![]).await.expect("join");
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).expect("json");
    assert_eq!(again["idempotent_replay"], true);
    let other = run(vec!["--period".into(), "0.2".into()])
        .await
        .expect("join");
    assert!(!other.status.success());
    assert!(String::from_utf8_lossy(&other.stderr).contains("409"));
    assert_eq!(app.rest.count(&dataset).await, 20);

    // A record format with a query is refused rather than the query ignored.
    let resp = app
        .rest
        .request(
            reqwest::Method::POST,
            &format!("/v1/datasets/{dataset}/transitions?period=0.1"),
        )
        .header("content-type", "application/x-ndjson")
        .body("")
        .send()
        .await
        .expect("send");
    assert_eq!(resp.status(), reqwest::StatusCode::BAD_REQUEST);
    let err: serde_json::Value = resp.json().await.expect("json");
    assert!(
        err["error"]["message"]
            .as_str()
            .unwrap_or("")
            .contains("only for MCAP"),
        "{err}"
    );
    app.finish().await;
}

/// A schema whose only feature is the grade along the heading from a map: the bag carries no
/// feature, so the map fills it at every tick's pose (docs/design.md §2.2).
#[tokio::test]
async fn a_map_derived_feature_is_filled_at_each_ticks_pose() {
    use causalnav_core::terrain::MapFeature;
    let mut schema = schema();
    schema.features = vec![causalnav_core::estimate::FeatureDim {
        name: "pitch".into(),
        map: Some(MapFeature::GradeAlong),
    }];
    schema.pose = Some(store_support::xy_yaw_pose());
    let map = crate::api_terrain::plane();
    let body = bag(&drive(Kinds::OdometryTwist, 2.0, None), 4096);
    let (report, ds) = store_support::ingest_with_map(
        &schema,
        Some(&map),
        MCAP_CONTENT_TYPE,
        "episode=run",
        &body,
        4096,
    )
    .await;
    assert_eq!(report.expect("import").inserted, 20);
    assert_rows(&ds, &expected_rows(21, "run-1", 0), 0);
    for k in 0..ds.len {
        let yaw = ds.state[3 * k + 2];
        let want = crate::api_terrain::grade(yaw);
        assert!(
            (ds.feature[k] - want).abs() < 1e-5,
            "row {k}: {} vs {want}",
            ds.feature[k]
        );
    }
}

fn terminal_msg(t: f64, what: &str) -> Msg {
    Msg {
        topic: "/terminal",
        type_name: "std_msgs/msg/String",
        time: ns(t),
        data: encode_cdr(&StdString { data: what.into() }).expect("encode terminal"),
    }
}

#[tokio::test]
async fn a_terminal_message_marks_the_transition_it_ends_and_the_episode() {
    let mut messages = drive(Kinds::OdometryTwist, 2.0, None);
    messages.push(terminal_msg(0.95, "failure"));
    messages.sort_by_key(|m| m.time);
    let body = bag(&messages, 4096);
    let (report, ds) = import(body.clone(), "episode=run&terminal_topic=/terminal", 4096)
        .await
        .expect("import");
    let m = mcap_report(&report);
    assert_eq!((m.terminal_messages, m.unattached_terminals), (1, 0));
    // Episode 1 runs to the first tick at or after the message (1.0 s): 11 ticks, 10 rows, the
    // last of them the failure. Episode 2 restarts at the next pose (1.02 s) and runs to 2.0 s.
    assert_eq!(m.episodes, 2);
    assert_eq!(report.inserted, 19);
    assert_rows(&ds, &expected_rows(11, "run-1", 0), 0);
    let terminal = ds.terminal.as_ref().expect("a terminal column");
    assert_eq!(terminal[9], Some(Terminal::Failure));
    assert_eq!(terminal.iter().filter(|t| t.is_some()).count(), 1);
    assert!(ds.episode[10..].iter().all(|e| e == "run-2"));
    assert_eq!(ds.failure_count(), 1);
    // Without `terminal_topic` the topic is another one the import skips.
    let (report, ds) = import(body, "episode=run", 4096).await.expect("import");
    assert_eq!(report.inserted, 20);
    assert!(ds.terminal.is_none());
    // Text that is neither `failure` nor `goal` is refused, naming the message.
    let mut bad = drive(Kinds::OdometryTwist, 2.0, None);
    bad.push(terminal_msg(0.5, "crashed"));
    bad.sort_by_key(|m| m.time);
    let err = import(bag(&bad, 4096), "terminal_topic=/terminal", 4096)
        .await
        .expect_err("unknown terminal");
    let text = err.to_string();
    assert!(
        text.contains("crashed") && text.contains("/terminal"),
        "{text}"
    );
    // The terminal topic must carry std_msgs/msg/String, and be a topic of its own.
    let mut twist = drive(Kinds::OdometryTwist, 2.0, None);
    twist.push(Msg {
        topic: "/terminal",
        ..command_msg(Kinds::OdometryTwist, 0.5, 0.0, 0.0)
    });
    twist.sort_by_key(|m| m.time);
    let err = import(bag(&twist, 4096), "terminal_topic=/terminal", 4096)
        .await
        .expect_err("wrong type");
    assert!(err.to_string().contains("std_msgs/msg/String"), "{err}");
    let err = import(bag(&bad, 4096), "terminal_topic=/cmd_vel", 4096)
        .await
        .expect_err("shared topic");
    assert!(
        matches!(&err, IngestError::Mapping { field, .. } if field == "terminal_topic"),
        "{err}"
    );
}
