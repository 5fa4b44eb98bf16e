//! `causalnav bench upload`: NDJSON ingest into a fresh SQLite file through the same streaming
//! path as `POST /v1/datasets/{id}/transitions` (docs/design.md §5.1), with peak memory.
use crate::ingest::{ingest, UploadFormat};
use crate::store;
use bytes::Bytes;
use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, Pose, Schema, StateDim};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::convert::Infallible;
use std::fmt::Write as _;
use std::time::Instant;

pub mod import_mcap;
pub mod import_parquet;
pub mod map_query;
pub mod map_upload;

/// What to upload.
#[derive(Debug, Clone)]
pub struct UploadBenchOptions {
    /// Transitions in the one upload.
    pub rows: usize,
    /// Bytes per body chunk handed to the ingest (an HTTP body arrives in such pieces).
    pub chunk_bytes: usize,
    /// Seed of the generated rows.
    pub seed: u64,
    /// The body's encoding.
    pub format: UploadFormat,
}

/// The measured figures, as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct UploadReport {
    /// Transitions uploaded.
    pub rows: usize,
    /// The body's encoding.
    pub format: UploadFormat,
    /// Body bytes streamed.
    pub body_bytes: u64,
    /// Wall time of the upload (generation included).
    pub upload_s: f64,
    /// Transitions stored per second.
    pub rows_per_s: f64,
    /// Body throughput in MiB/s.
    pub mib_per_s: f64,
    /// Baseline in the same run: generating and draining the same body without storing it.
    pub generate_only_s: f64,
    /// `upload_s / generate_only_s`: what the parse, validation and store add to the body.
    pub upload_over_generation: f64,
    /// Peak resident set of the process during the upload, MiB (None off Linux).
    pub peak_rss_mib: Option<f64>,
    /// Whether the peak was reset before the upload (otherwise it includes earlier work).
    pub peak_rss_reset: bool,
    /// Size of the SQLite file and its WAL after the upload, MiB.
    pub database_mib: f64,
}

/// The reference schema of docs/design.md §7: (x, y, heading) plus one feature, 25 actions.
pub fn reference_schema() -> Schema {
    let dim = |name: &str, kind| StateDim {
        name: name.into(),
        kind,
    };
    let actions = (0..25)
        .map(|i| {
            let (v, w) = (1.0 + (i / 5) as f64, -1.0 + 0.5 * (i % 5) as f64);
            ActionSpec {
                name: format!("a{i}"),
                params: vec![v, w],
            }
        })
        .collect();
    Schema {
        state: vec![
            dim("x", DimKind::Linear),
            dim("y", DimKind::Linear),
            dim("heading", DimKind::Angle),
        ],
        features: vec![FeatureDim::logged("friction")],
        action_params: vec!["v".into(), "w".into()],
        actions,
        pose: Some(Pose {
            x: "x".into(),
            y: "y".into(),
            heading: "heading".into(),
        }),
        map: None,
    }
}

/// A seeded NDJSON or CSV body of `rows` transitions (the same values in either), produced chunk
/// by chunk so that the benchmark itself never holds the whole upload.
fn body(
    rows: usize,
    chunk_bytes: usize,
    seed: u64,
    format: UploadFormat,
) -> impl futures::Stream<Item = Result<Bytes, Infallible>> {
    let rng = StdRng::seed_from_u64(seed);
    futures::stream::unfold((0usize, rng), move |(mut next, mut rng)| async move {
        if next >= rows {
            return None;
        }
        let mut buf = String::with_capacity(chunk_bytes + 256);
        if next == 0 && format == UploadFormat::Csv {
            buf.push_str(
                "episode,t,x,y,heading,friction,action,next_x,next_y,next_heading,propensity\n",
            );
        }
        while next < rows && buf.len() < chunk_bytes {
            let (x, y, h, c): (f64, f64, f64, f64) = (
                rng.random_range(-50.0..50.0),
                rng.random_range(-50.0..50.0),
                rng.random_range(-3.1..3.1),
                rng.random_range(0.1..0.9),
            );
            let a = rng.random_range(0..25u32);
            let (dx, dy, dh): (f64, f64, f64) = (
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.3..0.3),
            );
            let (episode, t, nx, ny, nh) = (next / 1000, next % 1000, x + dx, y + dy, h + dh);
            // Infallible: writing to a String cannot fail.
            let _ = match format {
                UploadFormat::Csv => writeln!(
                    buf,
                    "run-{episode},{t},{x},{y},{h},{c},{a},{nx},{ny},{nh},0.04"
                ),
                UploadFormat::Ndjson | UploadFormat::JsonArray => writeln!(
                    buf,
                    r#"{{"episode":"run-{episode}","t":{t},"state":[{x},{y},{h}],"feature":[{c}],"action":{a},"next_state":[{nx},{ny},{nh}],"propensity":0.04}}"#
                ),
            };
            next += 1;
        }
        Some((Ok(Bytes::from(buf)), (next, rng)))
    })
}

/// A directory under the system temp dir, removed when dropped.
struct ScratchDir(std::path::PathBuf);

impl ScratchDir {
    fn new() -> Result<Self, String> {
        let path =
            std::env::temp_dir().join(format!("causalnav-bench-upload-{}", std::process::id()));
        std::fs::create_dir_all(&path)
            .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        Ok(Self(path))
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        // Best effort: a leftover scratch file is harmless, a panic in drop is not.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Upload `opts.rows` generated transitions into a new SQLite file in a temporary directory.
pub async fn run(opts: &UploadBenchOptions) -> Result<UploadReport, String> {
    use futures::StreamExt;
    let t = Instant::now();
    let mut drained = 0u64;
    if opts.format == UploadFormat::JsonArray {
        return Err("the upload benchmark generates NDJSON or CSV".into());
    }
    let mut gen = Box::pin(body(opts.rows, opts.chunk_bytes, opts.seed, opts.format));
    while let Some(Ok(chunk)) = gen.next().await {
        drained += chunk.len() as u64;
    }
    let generate_only_s = t.elapsed().as_secs_f64();

    let dir = ScratchDir::new()?;
    let path = dir.0.join("bench.db");
    let (store, info) = bench_dataset(&path).await?;
    let peak_rss_reset = causalnav_core::bench::reset_peak_rss();
    let t = Instant::now();
    let report = ingest(
        store.as_ref(),
        info.id,
        Some(match opts.format {
            UploadFormat::Csv => "text/csv",
            UploadFormat::Ndjson | UploadFormat::JsonArray => "application/x-ndjson",
        }),
        body(opts.rows, opts.chunk_bytes, opts.seed, opts.format),
        None,
        u64::MAX,
    )
    .await
    .map_err(|e| e.to_string())?;
    let upload_s = t.elapsed().as_secs_f64();
    let peak_rss_mib = causalnav_core::bench::peak_rss_mib();
    if report.inserted != opts.rows as u64 {
        return Err(format!(
            "stored {} of {} transitions",
            report.inserted, opts.rows
        ));
    }
    let size = |p: &std::path::Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let wal = dir.0.join("bench.db-wal");
    let database_mib = (size(&path) + size(&wal)) as f64 / (1024.0 * 1024.0);
    Ok(UploadReport {
        format: opts.format,
        rows: opts.rows,
        body_bytes: drained,
        upload_s,
        rows_per_s: opts.rows as f64 / upload_s,
        mib_per_s: drained as f64 / (1024.0 * 1024.0) / upload_s,
        generate_only_s,
        upload_over_generation: upload_s / generate_only_s,
        peak_rss_mib,
        peak_rss_reset,
        database_mib,
    })
}

/// A new SQLite file at `path` holding one empty dataset of the reference schema.
async fn bench_dataset(
    path: &std::path::Path,
) -> Result<(std::sync::Arc<dyn store::Store>, store::DatasetInfo), String> {
    let url = format!("sqlite:{}", path.display());
    let store = store::connect(&url).await.map_err(|e| e.to_string())?;
    let info = store
        .create_dataset("bench", &reference_schema())
        .await
        .map_err(|e| e.to_string())?;
    Ok((store, info))
}

/// A container file's import from disk into a fresh SQLite dataset of the reference schema
/// (docs/design.md §5.1d, §5.1e), timed with its peak memory, and the NDJSON upload of as many
/// rows in the same run as the baseline.
struct FileImport {
    transitions: u64,
    import_s: f64,
    peak_rss_mib: Option<f64>,
    peak_rss_reset: bool,
    ndjson_rows_per_s: f64,
}

/// Import `file` (inside `dir`, which is removed before the baseline opens its own) and check
/// that it stored `expected` transitions.
async fn import_file(
    dir: ScratchDir,
    file: &std::path::Path,
    content_type: &str,
    query: &str,
    expected: u64,
    seed: u64,
) -> Result<FileImport, String> {
    let (store, info) = bench_dataset(&dir.0.join("bench.db")).await?;
    let peak_rss_reset = causalnav_core::bench::reset_peak_rss();
    let t = Instant::now();
    let f = tokio::fs::File::open(file)
        .await
        .map_err(|e| e.to_string())?;
    let body = tokio_util::io::ReaderStream::with_capacity(f, 1 << 16);
    let report = crate::ingest::ingest_with_query(
        store.as_ref(),
        info.id,
        Some(content_type),
        Some(query),
        body,
        None,
        u64::MAX,
    )
    .await
    .map_err(|e| e.to_string())?;
    let import_s = t.elapsed().as_secs_f64();
    let peak_rss_mib = causalnav_core::bench::peak_rss_mib();
    if report.inserted != expected {
        return Err(format!(
            "stored {} transitions, expected {expected}: {:?}",
            report.inserted, report.import
        ));
    }
    drop(store);
    drop(dir);
    let ndjson = run(&UploadBenchOptions {
        rows: report.inserted as usize,
        chunk_bytes: 64 * 1024,
        seed,
        format: UploadFormat::Ndjson,
    })
    .await?;
    Ok(FileImport {
        transitions: report.inserted,
        import_s,
        peak_rss_mib,
        peak_rss_reset,
        ndjson_rows_per_s: ndjson.rows_per_s,
    })
}
