//! NDJSON upload throughput and peak memory into a SQLite file (issue 4 target: ≥ 200k
//! transitions/s for 3 state + 1 feature dims, peak RSS < 300 MB for 5M rows).
//!
//! `cargo bench --bench upload -- [rows]` (default 5,000,000). The body is streamed from a small
//! pool of pre-rendered 64 KiB frames, so the client side costs neither CPU nor memory worth
//! measuring; prints one JSON line.
use bytes::Bytes;
use causalnav::api::upload::ingest;
use causalnav::estimate::{ActionSpec, DimKind, FeatureDim, Schema, StateDim};
use causalnav::store::{SqliteStore, Store};
use std::time::Instant;

fn schema() -> Schema {
    let dim = |n: &str, kind| StateDim {
        name: n.into(),
        kind,
    };
    Schema {
        state: vec![
            dim("x", DimKind::Linear),
            dim("y", DimKind::Linear),
            dim("heading", DimKind::Angle),
        ],
        features: vec![FeatureDim {
            name: "friction".into(),
        }],
        action_params: vec!["v".into(), "w".into()],
        actions: (0..9)
            .map(|i| ActionSpec {
                name: format!("a{i}"),
                params: vec![(i / 3) as f64, (i % 3) as f64 - 1.0],
            })
            .collect(),
        pose: None,
    }
}

/// A frame of whole NDJSON lines starting at row `first`; returns the frame and its row count.
fn frame(first: usize, target_bytes: usize) -> (Bytes, usize) {
    let mut out = String::with_capacity(target_bytes + 512);
    let mut i = first;
    while out.len() < target_bytes {
        let x = (i % 1000) as f64 * 0.013;
        let y = (i % 777) as f64 * 0.021 - 4.0;
        let h = ((i % 629) as f64 - 314.0) * 0.01;
        let c = 0.1 + (i % 9) as f64 * 0.1;
        out.push_str(&format!(
            "{{\"episode\":\"run-{}\",\"t\":{},\"state\":[{x},{y},{h}],\"feature\":[{c}],\"action\":{},\"next_state\":[{},{},{}]}}\n",
            i / 500,
            i % 500,
            i % 9,
            x + 0.05,
            y - 0.01,
            h * 0.99
        ));
        i += 1;
    }
    (Bytes::from(out), i - first)
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let rows: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5_000_000);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async move {
        let dir = tempfile::tempdir().expect("temp dir");
        let url = format!("sqlite:{}", dir.path().join("bench.db").display());
        let store = SqliteStore::connect(&url).await.expect("open sqlite");
        let info = store
            .create_dataset("bench", &schema())
            .await
            .expect("dataset");
        let mut pool = Vec::new();
        let mut row = 0;
        for _ in 0..64 {
            let (b, n) = frame(row, 64 * 1024);
            pool.push((b, n));
            row += n;
        }
        // Cycle the pool until `rows` rows have been sent (the last frame may overshoot).
        let mut sent = 0usize;
        let mut k = 0usize;
        let mut frames = Vec::new();
        while sent < rows {
            let (b, n) = &pool[k % pool.len()];
            frames.push(b.clone());
            sent += n;
            k += 1;
        }
        let bytes: usize = frames.iter().map(Bytes::len).sum();
        let body = futures::stream::iter(frames.into_iter().map(Ok::<_, std::io::Error>));
        let start = Instant::now();
        let report = ingest(
            &store,
            info.id,
            Some("application/x-ndjson"),
            body,
            None,
            u64::MAX,
        )
        .await
        .expect("ingest");
        let secs = start.elapsed().as_secs_f64();
        assert_eq!(report.inserted as usize, sent);
        let db_bytes = std::fs::metadata(dir.path().join("bench.db")).map_or(0, |m| m.len());
        println!(
            "{}",
            serde_json::json!({
                "bench": "upload_ndjson_sqlite",
                "rows": sent,
                "body_mb": bytes as f64 / 1e6,
                "seconds": secs,
                "rows_per_second": sent as f64 / secs,
                "peak_rss_mb": peak_rss_mb(),
                "db_file_mb": db_bytes as f64 / 1e6,
            })
        );
    });
}
