//! The dashboard's targets (docs/design.md §5.5), in headless chromium against a real server:
//! - bytes transferred by the first load of the policy page (the page, its assets and the API
//!   replies it needs to draw its first map), gzip on, as a browser asks for it;
//! - time from navigation to the first drawn map of a 4096-state policy (64 × 64 cells), against
//!   the time of the slice request alone from this process, in the same run;
//! - live latency: from a job row's `finished_at` to the job page showing the status, against a
//!   client polling `GET /v1/jobs/{id}` every 50 ms in the same run.
//!
//! `cargo bench --bench ui -- [runs]` (default 5). Needs chromium and chromedriver (Debian's
//! `chromium`, `chromium-driver`). Prints one JSON document.
#[path = "../tests/integration/browser/mod.rs"]
mod browser;
#[path = "../tests/integration/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use browser::{epoch_ms, Browser};
use common::*;
use serde_json::{json, Value};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

async fn bench(runs: usize) -> Value {
    let Some(b) = Browser::start("bench ui").await else {
        std::process::exit(2);
    };
    let app = TestApp::start_with(|c| c.workers = 1).await;
    let base = app.rest.base.clone();
    let dataset = app.dataset_with(20_000, 3).await;
    eprintln!("planning a 4096-state policy ...");
    app.plan(&plan_spec(&dataset, "big", 4096, "-(x*x + y*y)"))
        .await;

    b.open(&format!("{base}/ui")).await;
    b.eval(
        "sessionStorage.setItem('causalnav.token', arguments[0]);",
        vec![json!(ADMIN)],
    )
    .await;

    // First drawn map and bytes of the first load.
    let (mut drawn, mut fetched, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..runs {
        // A new document each time: a hash change alone would not reload the page.
        b.open("about:blank").await;
        b.open(&format!("{base}/ui#/policies/big")).await;
        b.wait_count("svg#policy-map rect.cell", 64 * 64, Duration::from_secs(60))
            .await;
        let timing = b
            .eval(
                "const m = performance.getEntriesByName('map-drawn')[0];
                 const nav = performance.getEntriesByType('navigation')[0];
                 const res = performance.getEntriesByType('resource');
                 return {drawn: m ? m.startTime : null,
                         bytes: nav.transferSize + res.reduce((s, r) => s + r.transferSize, 0),
                         decoded: nav.decodedBodySize + res.reduce((s, r) => s + r.decodedBodySize, 0),
                         requests: res.length + 1};",
                vec![],
            )
            .await;
        drawn.push(timing["drawn"].as_f64().unwrap_or(f64::NAN));
        bytes.push(timing.clone());
        let t = Instant::now();
        let (s, _) = app.get("/v1/policies/big/slice?grid=64").await;
        assert_eq!(s, 200);
        fetched.push(t.elapsed().as_secs_f64() * 1e3);
    }

    // Live latency: the page against a 50 ms poller, on the same small jobs.
    let (mut page, mut poller) = (Vec::new(), Vec::new());
    for k in 0..runs {
        let job = app
            .submit(&plan_spec(
                &dataset,
                &format!("live{k}"),
                256,
                "-(x*x + y*y)",
            ))
            .await;
        b.open("about:blank").await;
        b.open(&format!("{base}/ui#/jobs/{job}")).await;
        let poll = async {
            loop {
                let j = app.job(&job).await;
                if j["status"] == "succeeded" {
                    return (wall_clock_ms(), j);
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        };
        let (seen_ms, j) = poll.await;
        b.wait_text("#job-status", "succeeded", Duration::from_secs(120))
            .await;
        let shown = b
            .eval("return Number(document.body.dataset.jobStatusAt);", vec![])
            .await
            .as_f64()
            .unwrap_or(f64::NAN);
        let finished = epoch_ms(j["finished_at"].as_str().unwrap()).unwrap_or(0) as f64;
        page.push(shown - finished);
        poller.push(seen_ms as f64 - finished);
    }
    b.close().await;
    app.finish().await;
    json!({
        "runs": runs,
        "policy_support_states": 4096,
        "first_map_ms": {"median": median(drawn.clone()), "all": drawn},
        "slice_request_ms": {"median": median(fetched.clone()), "all": fetched},
        "first_map_over_slice_request": median(drawn) / median(fetched),
        "first_load": bytes,
        "live_latency_ms": {"page_median": median(page.clone()), "page": page,
                            "poller_50ms_median": median(poller.clone()), "poller": poller},
    })
}

fn wall_clock_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

fn main() {
    let runs: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime");
    let report = rt.block_on(bench(runs));
    println!(
        "{}",
        serde_json::to_string_pretty(&report).unwrap_or_default()
    );
}
