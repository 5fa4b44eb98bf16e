//! `causalnav upload` against a real server on ephemeral ports (docs/design.md §5.1, "The
//! command-line uploader"): every format stored in full, a re-run replayed by the content key,
//! and refusals printed with the row and column and nothing stored.
use crate::common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::process::Output;

/// Run `causalnav upload FILE --dataset ID` against `app` with `extra` arguments (and the admin
/// token unless they give one), off the runtime's threads (the server runs on them).
async fn upload(app: &TestApp, file: &Path, dataset: &str, extra: &[&str]) -> Output {
    let mut args: Vec<String> = vec![
        "upload".into(),
        file.display().to_string(),
        "--dataset".into(),
        dataset.into(),
        "--rest-url".into(),
        app.rest.base.clone(),
    ];
    if !extra.contains(&"--token") {
        args.extend(["--token".into(), ADMIN.into()]);
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_causalnav"))
            .args(&args)
            .env_remove("CAUSALNAV_TOKEN")
            .env_remove("CAUSALNAV_REST_URL")
            .output()
            .expect("run causalnav upload")
    })
    .await
    .expect("join")
}

fn report(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "upload failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the report is JSON")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_format_is_stored_and_a_rerun_replays_by_content() {
    let app = TestApp::start().await;
    let dir = tempfile::tempdir().unwrap();
    let dataset = app.rest.create_dataset().await;

    let nd = dir.path().join("run1.ndjson");
    std::fs::write(&nd, ndjson(&transitions(300, 1))).unwrap();
    let first = upload(&app, &nd, &dataset, &[]).await;
    let r = report(&first);
    assert_eq!(r["inserted"], 300, "{r}");
    assert_eq!(r["idempotent_replay"], false, "{r}");
    assert!(
        stderr(&first).contains("stored 300 transitions"),
        "{}",
        stderr(&first)
    );

    // The same file again: the key is the file's SHA-256, so the server replays its reply.
    let again = upload(&app, &nd, &dataset, &[]).await;
    let r = report(&again);
    assert_eq!(r["idempotent_replay"], true, "{r}");
    assert!(stderr(&again).contains("uploaded before (key sha256-"));
    assert_eq!(app.rest.count(&dataset).await, 300);

    // CSV and a JSON array, told apart by their extensions.
    let csv_file = dir.path().join("run2.csv");
    std::fs::write(&csv_file, csv(&transitions(120, 2))).unwrap();
    assert_eq!(
        report(&upload(&app, &csv_file, &dataset, &[]).await)["inserted"],
        120
    );
    let json_file = dir.path().join("run3.json");
    let rows = Value::Array(transitions(80, 3));
    std::fs::write(&json_file, rows.to_string()).unwrap();
    let r = report(&upload(&app, &json_file, &dataset, &[]).await);
    assert_eq!(r["inserted"], 80, "{r}");
    assert_eq!(r["total"], 500, "{r}");

    // Without a key, the same file is stored a second time, as the flag says.
    let r = report(&upload(&app, &nd, &dataset, &["--no-idempotency-key"]).await);
    assert_eq!(
        (r["inserted"].clone(), r["total"].clone()),
        (300.into(), 800.into())
    );
    app.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_name_the_row_and_nothing_is_stored() {
    let app = TestApp::start().await;
    let dir = tempfile::tempdir().unwrap();
    let dataset = app.rest.dataset_with(50, 9).await;

    let mut rows = transitions(40, 4);
    rows[2]["action"] = "fly".into();
    let bad = dir.path().join("bad.ndjson");
    std::fs::write(&bad, ndjson(&rows)).unwrap();
    let out = upload(&app, &bad, &dataset, &[]).await;
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("HTTP 400, invalid_row")
            && err.contains("row 3, column `action`")
            && err.contains("nothing from this file was stored"),
        "{err}"
    );
    assert!(out.stdout.is_empty(), "a refusal prints no report");
    assert_eq!(app.rest.count(&dataset).await, 50);

    // A key already used for another body is a conflict, with what to do about it.
    let good = dir.path().join("good.ndjson");
    std::fs::write(&good, ndjson(&transitions(10, 5))).unwrap();
    report(&upload(&app, &good, &dataset, &["--idempotency-key", "k-1"]).await);
    let other = dir.path().join("other.ndjson");
    std::fs::write(&other, ndjson(&transitions(10, 6))).unwrap();
    let out = upload(&app, &other, &dataset, &["--idempotency-key", "k-1"]).await;
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("HTTP 409") && stderr(&out).contains("--idempotency-key"),
        "{}",
        stderr(&out)
    );
    assert_eq!(app.rest.count(&dataset).await, 60);

    // A wrong token, an extension that names no format, and a file that is not there.
    let out = upload(&app, &good, &dataset, &["--token", "not-a-token-000000000"]).await;
    assert!(stderr(&out).contains("HTTP 401") && stderr(&out).contains("--token"));
    let txt = dir.path().join("rows.txt");
    std::fs::write(&txt, "").unwrap();
    let out = upload(&app, &txt, &dataset, &[]).await;
    assert!(
        stderr(&out).contains("name it with --format"),
        "{}",
        stderr(&out)
    );
    let out = upload(&app, &dir.path().join("missing.ndjson"), &dataset, &[]).await;
    assert!(
        !out.status.success() && stderr(&out).contains("cannot read"),
        "{}",
        stderr(&out)
    );
    assert_eq!(app.rest.count(&dataset).await, 60);
    app.finish().await;
}
