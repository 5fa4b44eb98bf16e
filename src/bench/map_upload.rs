//! `causalnav bench map-upload`: one elevation raster through `PUT /v1/maps/{name}` of a real
//! server in this process (docs/design.md §5.1f, §7), with the process's memory growth, and the
//! decoder alone on the same bytes in the same run as the baseline.
use super::ScratchDir;
use crate::serve::{self, ServeConfig};
use causalnav_core::terrain::{encode_raw, ElevationMap, MapGeometry, RasterDecoder, RasterFormat};
use serde::Serialize;
use std::time::Instant;

/// What to upload.
#[derive(Debug, Clone)]
pub struct MapUploadBenchOptions {
    /// Nodes per side of the square raster.
    pub side: u32,
    /// Bytes per piece the client sends (an HTTP body arrives in such pieces).
    pub piece_bytes: usize,
}

/// The measured figures, as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct MapUploadReport {
    /// Nodes in the raster.
    pub nodes: u64,
    /// Bytes of the raw body.
    pub body_mib: f64,
    /// Wall time of the `PUT`, from the first byte sent to the 201 reply.
    pub upload_s: f64,
    /// Body throughput of the upload, MiB/s.
    pub mib_per_s: f64,
    /// Baseline in the same run: the same bytes through the decoder alone, in memory.
    pub decode_only_s: f64,
    /// `upload_s / decode_only_s`: what HTTP, hashing and the store add to decoding.
    pub upload_over_decode: f64,
    /// Resident set before the upload, MiB (the body is on disk, not in memory).
    pub rss_before_mib: Option<f64>,
    /// Peak resident set during the upload, MiB.
    pub peak_rss_mib: Option<f64>,
    /// `(peak − before) / body`: the target is below 2.
    pub rss_growth_over_raster: Option<f64>,
    /// Whether the peak was reset before the upload (otherwise it includes earlier work).
    pub peak_rss_reset: bool,
    /// Size of the SQLite file and its WAL after the upload, MiB.
    pub database_mib: f64,
}

/// Hills and a ridge, so the heights are not one repeated value (which a store might shrink).
fn terrain(side: u32) -> Result<ElevationMap, String> {
    let g = MapGeometry {
        origin_x: 0.0,
        origin_y: 0.0,
        resolution: 0.25,
        cols: side,
        rows: side,
    };
    let s = f64::from(side);
    let heights = (0..side)
        .flat_map(|j| {
            (0..side).map(move |i| {
                let (x, y) = (f64::from(i) / s, f64::from(j) / s);
                let hills = (9.0 * x).sin() * (7.0 * y).cos();
                let ridge = (-((x - y) * 12.0).powi(2)).exp();
                (3.0 * hills + 5.0 * ridge) as f32
            })
        })
        .collect();
    ElevationMap::new(g, heights).map_err(|e| e.to_string())
}

/// Write the raster to a file, start a server on a fresh SQLite file, and `PUT` the file.
pub async fn run(opts: &MapUploadBenchOptions) -> Result<MapUploadReport, String> {
    if opts.side < 2 || opts.piece_bytes == 0 {
        return Err("the side must be ≥ 2 nodes and pieces ≥ 1 byte".into());
    }
    let dir = ScratchDir::new()?;
    let file = dir.0.join("map.cnelev");
    let body = encode_raw(&terrain(opts.side)?);
    let body_bytes = body.len() as u64;

    let t = Instant::now();
    let mut decoder = RasterDecoder::new(RasterFormat::Raw, u64::MAX);
    for piece in body.chunks(opts.piece_bytes) {
        decoder.push(piece).map_err(|e| e.to_string())?;
    }
    let decoded = decoder.finish().map_err(|e| e.to_string())?;
    let decode_only_s = t.elapsed().as_secs_f64();
    drop(decoded);
    std::fs::write(&file, &body).map_err(|e| e.to_string())?;
    drop(body);

    let mut config = ServeConfig::ephemeral(format!("sqlite:{}", dir.0.join("bench.db").display()));
    config.insecure_no_auth = true;
    config.workers = 0;
    let server = serve::start(config).await.map_err(|e| e.to_string())?;
    let url = format!("{}/v1/maps/bench", server.rest_url());
    let client = reqwest::Client::new();

    let rss_before_mib = causalnav_core::bench::rss_mib();
    let peak_rss_reset = causalnav_core::bench::reset_peak_rss();
    let t = Instant::now();
    let f = tokio::fs::File::open(&file)
        .await
        .map_err(|e| e.to_string())?;
    let stream = tokio_util::io::ReaderStream::with_capacity(f, opts.piece_bytes);
    let reply = client
        .put(&url)
        .header("content-type", crate::service::RAW_MAP_CONTENT_TYPE)
        .header("content-length", body_bytes)
        .body(reqwest::Body::wrap_stream(stream))
        .send()
        .await
        .map_err(|e| e.to_string())?;
    let status = reply.status();
    let text = reply.text().await.map_err(|e| e.to_string())?;
    let upload_s = t.elapsed().as_secs_f64();
    let peak_rss_mib = causalnav_core::bench::peak_rss_mib();
    if status != reqwest::StatusCode::CREATED {
        return Err(format!("the upload answered {status}: {text}"));
    }
    server.shutdown().await.map_err(|e| e.to_string())?;

    let size = |p: &std::path::Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let database_mib =
        (size(&dir.0.join("bench.db")) + size(&dir.0.join("bench.db-wal"))) as f64 / MIB;
    let body_mib = body_bytes as f64 / MIB;
    Ok(MapUploadReport {
        nodes: u64::from(opts.side) * u64::from(opts.side),
        body_mib,
        upload_s,
        mib_per_s: body_mib / upload_s,
        decode_only_s,
        upload_over_decode: upload_s / decode_only_s,
        rss_before_mib,
        peak_rss_mib,
        rss_growth_over_raster: rss_before_mib
            .zip(peak_rss_mib)
            .map(|(before, peak)| (peak - before) / body_mib),
        peak_rss_reset,
        database_mib,
    })
}

const MIB: f64 = 1024.0 * 1024.0;
