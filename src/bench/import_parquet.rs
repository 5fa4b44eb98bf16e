//! `causalnav bench import-parquet`: a generated LeRobot-layout Parquet file (one row per frame)
//! read from disk through the upload route's Parquet path into a fresh SQLite file
//! (docs/design.md §5.1e), with peak memory, against the NDJSON upload of as many transitions in
//! the same run.
use super::{reference_schema, ScratchDir};
use crate::ingest::PARQUET_CONTENT_TYPE;
use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// What to generate and import.
#[derive(Debug, Clone)]
pub struct ParquetBenchOptions {
    /// Frames to generate (one transition each, less one per episode).
    pub frames: usize,
    /// Frames per episode.
    pub episode_frames: usize,
    /// Rows per row group.
    pub row_group_rows: usize,
    /// Seed of the generated frames.
    pub seed: u64,
}

/// The measured figures, as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct ParquetBenchReport {
    /// Transitions stored.
    pub transitions: u64,
    /// Rows (frames) in the file.
    pub frames: u64,
    /// The file's size, MiB (snappy pages).
    pub file_mib: f64,
    /// Writing the file (not part of the import).
    pub generate_s: f64,
    /// Wall time of the import, from the file on disk to the committed transaction (spooling
    /// the body to a temporary file included).
    pub import_s: f64,
    /// Transitions stored per second.
    pub transitions_per_s: f64,
    /// Peak resident set of the process during the import, MiB (None off Linux).
    pub peak_rss_mib: Option<f64>,
    /// Whether the peak was reset before the import.
    pub peak_rss_reset: bool,
    /// Baseline in the same run: the NDJSON upload of as many transitions (`bench upload`).
    pub ndjson_transitions_per_s: f64,
    /// `transitions_per_s / ndjson_transitions_per_s`.
    pub over_ndjson: f64,
}

fn write_file(path: &std::path::Path, opts: &ParquetBenchOptions) -> Result<(), String> {
    let e = |e: parquet::errors::ParquetError| e.to_string();
    let actions = reference_schema().actions;
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .set_max_row_group_row_count(Some(opts.row_group_rows))
        .build();
    let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
    let mut writer: Option<parquet::arrow::ArrowWriter<std::fs::File>> = None;
    let mut file = Some(file);
    let (mut x, mut y, mut h) = (0.0f32, 0.0f32, 0.0f32);
    let mut done = 0usize;
    while done < opts.frames {
        let n = (opts.frames - done).min(65_536);
        let mut episode = Vec::with_capacity(n);
        let mut frame = Vec::with_capacity(n);
        let mut state = FixedSizeListBuilder::new(Float32Builder::with_capacity(3 * n), 3);
        let mut action = FixedSizeListBuilder::new(Float32Builder::with_capacity(2 * n), 2);
        for i in done..done + n {
            let k = i % opts.episode_frames;
            if k == 0 {
                (x, y, h) = (0.0, 0.0, 0.0);
            }
            episode.push((i / opts.episode_frames) as i64);
            frame.push(k as i64);
            state.values().append_slice(&[x, y, h]);
            state.append(true);
            let a = &actions[rng.random_range(0..actions.len())];
            let (v, w) = (a.params[0] as f32, a.params[1] as f32);
            action.values().append_slice(&[v + 0.01, w]);
            action.append(true);
            x += 0.1 * v * h.cos();
            y += 0.1 * v * h.sin();
            h += 0.1 * w;
        }
        let batch = RecordBatch::try_from_iter([
            (
                "episode_index",
                Arc::new(Int64Array::from(episode)) as ArrayRef,
            ),
            ("frame_index", Arc::new(Int64Array::from(frame)) as ArrayRef),
            ("observation.state", Arc::new(state.finish()) as ArrayRef),
            ("action", Arc::new(action.finish()) as ArrayRef),
            (
                "friction",
                Arc::new(Float64Array::from(vec![0.5; n])) as ArrayRef,
            ),
        ])
        .map_err(|e| e.to_string())?;
        if writer.is_none() {
            let f = file.take().ok_or("the file was taken twice")?;
            writer = Some(
                parquet::arrow::ArrowWriter::try_new(f, batch.schema(), Some(props.clone()))
                    .map_err(e)?,
            );
        }
        if let Some(w) = writer.as_mut() {
            w.write(&batch).map_err(e)?;
        }
        done += n;
    }
    if let Some(w) = writer {
        w.close().map_err(e)?;
    }
    Ok(())
}

/// Generate the file, import it into a new SQLite file, and time the NDJSON baseline.
pub async fn run(opts: &ParquetBenchOptions) -> Result<ParquetBenchReport, String> {
    if opts.episode_frames < 2 || opts.row_group_rows == 0 || opts.frames == 0 {
        return Err("episode frames must be ≥ 2, row groups and frames ≥ 1".into());
    }
    let dir = ScratchDir::new()?;
    let path = dir.0.join("bench.parquet");
    let t = Instant::now();
    write_file(&path, opts)?;
    let generate_s = t.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(&path).map_err(|e| e.to_string())?.len();

    let episodes = opts.frames.div_ceil(opts.episode_frames) as u64;
    let expected = opts.frames as u64 - episodes;
    let done = super::import_file(
        dir,
        &path,
        PARQUET_CONTENT_TYPE,
        "feature=friction&tolerance=0.02",
        expected,
        opts.seed,
    )
    .await?;
    let transitions_per_s = done.transitions as f64 / done.import_s;
    Ok(ParquetBenchReport {
        transitions: done.transitions,
        frames: opts.frames as u64,
        file_mib: file_bytes as f64 / (1024.0 * 1024.0),
        generate_s,
        import_s: done.import_s,
        transitions_per_s,
        peak_rss_mib: done.peak_rss_mib,
        peak_rss_reset: done.peak_rss_reset,
        ndjson_transitions_per_s: done.ndjson_rows_per_s,
        over_ndjson: transitions_per_s / done.ndjson_rows_per_s,
    })
}
