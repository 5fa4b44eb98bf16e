//! The REST API against its own OpenAPI document (docs/design.md §5.1 "Conformance"):
//! schemathesis, a property-based API tester, generates requests for every route of the document
//! a real server serves, valid and invalid, with and without a token, and checks every reply
//! against the document: no 5xx, only documented statuses, content types, headers and bodies,
//! invalid data refused and valid data accepted.
//!
//! schemathesis is a Python package; `.ci/run` installs it and names its `st` executable in
//! `SCHEMATHESIS`. Without that variable the test says it was skipped.
use crate::common;

use common::*;
use serde_json::Value;

/// Requests per route and phase: enough for the coverage phase's boundary cases and a fuzzing
/// slice, bounded so that CI's run stays within minutes.
const MAX_EXAMPLES: &str = "60";

/// Path parameters filled with resources that exist, so the examples reach past 404.
fn with_examples(mut doc: Value, examples: &[(&str, &str, &str)]) -> Value {
    let Some(paths) = doc["paths"].as_object_mut() else {
        panic!("the document has no paths: {doc}");
    };
    for (path, item) in paths.iter_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for operation in item.values_mut() {
            let Some(params) = operation
                .get_mut("parameters")
                .and_then(Value::as_array_mut)
            else {
                continue;
            };
            for param in params {
                for (prefix, name, value) in examples {
                    if path.starts_with(prefix) && param["name"] == *name && param["in"] == "path" {
                        param["example"] = Value::String((*value).to_owned());
                    }
                }
            }
        }
    }
    doc
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_no_failure_on_any_route() {
    let Ok(st) = std::env::var("SCHEMATHESIS") else {
        println!(
            "skipped: schemathesis_finds_no_failure_on_any_route (SCHEMATHESIS not set; .ci/run installs it)"
        );
        return;
    };
    let app = TestApp::start().await;
    let dataset = app.dataset_with(400, 5).await;
    let done = app
        .plan(&plan_spec(&dataset, "track", 64, "-(x*x + y*y)"))
        .await;
    let job = done["id"].as_str().expect("job id").to_owned();
    let map = causalnav_core::terrain::ElevationMap::new(
        causalnav_core::terrain::MapGeometry {
            origin_x: 0.0,
            origin_y: 0.0,
            resolution: 1.0,
            cols: 4,
            rows: 3,
        },
        vec![0.5; 12],
    )
    .expect("a map");
    let put = app
        .request(reqwest::Method::PUT, "/v1/maps/yard")
        .header("content-type", "application/x-causalnav-elevation")
        .body(causalnav_core::terrain::encode_raw(&map))
        .send()
        .await
        .expect("PUT the map");
    assert_eq!(put.status(), 201);

    let (status, doc) = app.get("/openapi.json").await;
    assert_eq!(status, 200, "{doc}");
    let doc = with_examples(
        doc,
        &[
            ("/v1/datasets/", "id", &dataset),
            ("/v1/jobs/", "id", &job),
            ("/v1/policies/", "name", "track"),
            ("/v1/maps/", "name", "yard"),
        ],
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let schema = dir.path().join("openapi.json");
    std::fs::write(&schema, doc.to_string()).expect("write the document");

    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/schemathesis.toml");
    let out = tokio::process::Command::new(&st)
        .args(["--config-file", config])
        .arg("run")
        .arg(&schema)
        .args(["--url", &app.rest.base])
        .args(["--header", &format!("Authorization: Bearer {ADMIN}")])
        .args(["--max-examples", MAX_EXAMPLES])
        // The unfiltered job stream never ends by design (docs/design.md §5.5), so no request
        // to it completes; tests/api_dashboard.rs checks it, and its one-job form, directly.
        .args(["--exclude-path", "/v1/jobs/events"])
        .args(["--seed", "20261220"])
        .args(["--workers", "2"])
        .args(["--request-timeout", "30"])
        .env("NO_COLOR", "1")
        .current_dir(dir.path())
        .output()
        .await
        .unwrap_or_else(|e| panic!("run {st}: {e}"));
    let report = String::from_utf8_lossy(&out.stdout);
    println!("{report}");
    assert!(
        out.status.success(),
        "schemathesis found failures:\n{report}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    app.finish().await;
}
