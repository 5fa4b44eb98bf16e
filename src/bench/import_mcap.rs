//! `causalnav bench import-mcap`: a generated ROS 2 bag read from disk through the upload
//! route's MCAP path into a fresh SQLite file (docs/design.md §5.1d), with peak memory, against
//! the NDJSON upload of as many transitions in the same run.
use super::{reference_schema, ScratchDir};
use crate::ingest::ros2::{encode_cdr, Header, Odometry, Pose, Quaternion, Time, Twist, Vector3};
use crate::ingest::MCAP_CONTENT_TYPE;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// What to generate and import.
#[derive(Debug, Clone)]
pub struct McapBenchOptions {
    /// Control ticks (one transition each, less one per episode).
    pub transitions: usize,
    /// Odometry messages per control period (the command comes once per period).
    pub poses_per_period: usize,
    /// Ticks per episode; a 2 s pause in the odometry separates episodes.
    pub episode_ticks: usize,
    /// Seed of the generated drive.
    pub seed: u64,
}

/// The measured figures, as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct McapBenchReport {
    /// Transitions stored.
    pub transitions: u64,
    /// Messages in the file (odometry and commands).
    pub messages: u64,
    /// The file's size, MiB (zstd chunks, as `ros2 bag record` writes by default).
    pub file_mib: f64,
    /// Writing the file (not part of the import).
    pub generate_s: f64,
    /// Wall time of the import, from the file on disk to the committed transaction.
    pub import_s: f64,
    /// Transitions stored per second.
    pub transitions_per_s: f64,
    /// Messages decoded per second.
    pub messages_per_s: f64,
    /// File throughput, MiB/s.
    pub file_mib_per_s: f64,
    /// Peak resident set of the process during the import, MiB (None off Linux).
    pub peak_rss_mib: Option<f64>,
    /// Whether the peak was reset before the import.
    pub peak_rss_reset: bool,
    /// Baseline in the same run: the NDJSON upload of as many transitions (`bench upload`).
    pub ndjson_transitions_per_s: f64,
    /// `transitions_per_s / ndjson_transitions_per_s`.
    pub over_ndjson: f64,
}

/// The control period, 0.1 s. Times are kept in integer nanoseconds so that every tick falls
/// exactly on an odometry sample and the row count is known in advance.
const PERIOD_NS: u64 = 100_000_000;
const BASE_NS: u64 = 1_700_000_000_000_000_000;

/// Write the bag: a unicycle driving the reference schema's 25 (v, w) actions, one chosen at
/// random per tick, its command 1 ms before the tick and 0.01 off in v.
fn write_bag(path: &std::path::Path, opts: &McapBenchOptions) -> Result<u64, String> {
    let e = |e: mcap::McapError| e.to_string();
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let mut w = mcap::Writer::new(std::io::BufWriter::with_capacity(1 << 20, file)).map_err(e)?;
    let odom_schema = w
        .add_schema("nav_msgs/msg/Odometry", "ros2msg", b"")
        .map_err(e)?;
    let twist_schema = w
        .add_schema("geometry_msgs/msg/Twist", "ros2msg", b"")
        .map_err(e)?;
    let odom = w
        .add_channel(odom_schema, "/odom", "cdr", &BTreeMap::new())
        .map_err(e)?;
    let cmd = w
        .add_channel(twist_schema, "/cmd_vel", "cdr", &BTreeMap::new())
        .map_err(e)?;
    let actions = reference_schema().actions;
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let (mut x, mut y, mut h) = (0.0f64, 0.0f64, 0.0f64);
    let mut t = BASE_NS;
    let mut seq = 0u32;
    let mut messages = 0u64;
    let dt_ns = PERIOD_NS / opts.poses_per_period as u64;
    let dt = dt_ns as f64 / 1e9;
    let mut write = |w: &mut mcap::Writer<_>, channel, time: u64, data: &[u8]| {
        seq = seq.wrapping_add(1);
        messages += 1;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: seq,
                log_time: time,
                publish_time: time,
            },
            data,
        )
        .map_err(|e| e.to_string())
    };
    for tick in 0..opts.transitions {
        if tick > 0 && tick % opts.episode_ticks == 0 {
            t += 2_000_000_000;
        }
        let a = &actions[rng.random_range(0..actions.len())];
        let (v, wz) = (a.params[0], a.params[1]);
        let twist = Twist {
            linear: Vector3 {
                x: v + 0.01,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: wz,
            },
        };
        write(&mut w, cmd, t - 1_000_000, &encode_cdr(&twist)?)?;
        for j in 0..opts.poses_per_period as u64 {
            let at = t + j * dt_ns;
            let message = Odometry {
                header: Header {
                    stamp: Time {
                        sec: (at / 1_000_000_000) as i32,
                        nanosec: (at % 1_000_000_000) as u32,
                    },
                    frame_id: "odom".into(),
                },
                child_frame_id: "base_link".into(),
                pose: Pose {
                    position: Vector3 { x, y, z: 0.0 },
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: (h / 2.0).sin(),
                        w: (h / 2.0).cos(),
                    },
                },
                pose_covariance: [[0.0; 6]; 6],
                twist,
                twist_covariance: [[0.0; 6]; 6],
            };
            write(&mut w, odom, at, &encode_cdr(&message)?)?;
            x += v * h.cos() * dt;
            y += v * h.sin() * dt;
            h += wz * dt;
        }
        t += PERIOD_NS;
    }
    w.finish().map_err(e)?;
    Ok(messages)
}

/// Generate the bag, import it into a new SQLite file, and time the NDJSON baseline.
pub async fn run(opts: &McapBenchOptions) -> Result<McapBenchReport, String> {
    if opts.poses_per_period == 0 || opts.episode_ticks < 2 {
        return Err("poses per period must be ≥ 1 and episode ticks ≥ 2".into());
    }
    let dir = ScratchDir::new()?;
    let bag = dir.0.join("bench.mcap");
    let t = Instant::now();
    let messages = write_bag(&bag, opts)?;
    let generate_s = t.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(&bag).map_err(|e| e.to_string())?.len();

    let episodes = opts.transitions.div_ceil(opts.episode_ticks) as u64;
    let expected = opts.transitions as u64 - episodes;
    let done = super::import_file(
        dir,
        &bag,
        MCAP_CONTENT_TYPE,
        "state=x,y,yaw&feature=0.5&tolerance=0.02",
        expected,
        opts.seed,
    )
    .await?;
    let transitions_per_s = done.transitions as f64 / done.import_s;
    let mib = file_bytes as f64 / (1024.0 * 1024.0);
    Ok(McapBenchReport {
        transitions: done.transitions,
        messages,
        file_mib: mib,
        generate_s,
        import_s: done.import_s,
        transitions_per_s,
        messages_per_s: messages as f64 / done.import_s,
        file_mib_per_s: mib / done.import_s,
        peak_rss_mib: done.peak_rss_mib,
        peak_rss_reset: done.peak_rss_reset,
        ndjson_transitions_per_s: done.ndjson_rows_per_s,
        over_ndjson: transitions_per_s / done.ndjson_rows_per_s,
    })
}
