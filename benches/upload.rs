//! NDJSON upload throughput and peak memory into a SQLite file (issue 4 targets: ≥ 200k
//! transitions/s for 3 state + 1 feature dims, peak RSS < 300 MB for 5M rows).
//!
//! `cargo bench --bench upload -- [rows]` (default 5,000,000): the same measurement as
//! `causalnav bench upload` (`causalnav::bench`), printed as one JSON document.
use causalnav::bench::{run, UploadBenchOptions};

fn main() -> Result<(), String> {
    let rows: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5_000_000);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let opts = UploadBenchOptions {
        rows,
        chunk_bytes: 64 * 1024,
        seed: 7,
        format: causalnav::ingest::UploadFormat::Ndjson,
    };
    let report = rt.block_on(run(&opts))?;
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    println!("{json}");
    Ok(())
}
