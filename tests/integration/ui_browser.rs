//! The dashboard in a real browser (docs/design.md §5.5): a real server with a real dataset and
//! real plan jobs, and headless chromium driven through every page. Each page's elements, the
//! live progress, the maps' cell counts against the API's own numbers, the cancel button, labels
//! on every control, and a clean console are checked; a screenshot of each page is written to
//! `target/ui-screenshots/`. Without a chromedriver the test says it was skipped.
use crate::browser;
use crate::common;

use std::time::Duration;

use browser::{epoch_ms, Browser};
use common::*;
use serde_json::{json, Value};

const WAIT: Duration = Duration::from_secs(60);

/// Every `input`, `select` and `button` of the page that has neither a `<label>`, an
/// `aria-label`, nor (for a button) text: what a screen reader could not name.
const UNLABELLED: &str = "return [...document.querySelectorAll('input, select, button, textarea')]
    .filter(e => e.type !== 'hidden' && e.offsetParent !== null)
    .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label')
                 && !(e.tagName === 'BUTTON' && e.textContent.trim()))
    .map(e => e.outerHTML.slice(0, 120));";

async fn assert_labelled(b: &Browser, page: &str) {
    let bad = b.eval(UNLABELLED, vec![]).await;
    assert_eq!(
        bad,
        json!([]),
        "controls without a label on the {page} page"
    );
}

/// Console entries at level SEVERE (errors), with those `allowed` filtered out.
async fn console_errors(b: &Browser, allowed: &[&str]) -> Vec<String> {
    b.console()
        .await
        .into_iter()
        .filter(|(level, msg)| level == "SEVERE" && !allowed.iter().any(|a| msg.contains(a)))
        .map(|(_, msg)| msg)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_dashboard_page_in_chromium() {
    let Some(b) = Browser::start("every_dashboard_page_in_chromium").await else {
        return;
    };
    // One worker, so that the plan job waits in the queue behind the one the page cancels.
    let app = TestApp::start_with(|c| c.workers = 1).await;
    let base = app.rest.base.clone();
    let dataset = app.dataset_with(3000, 11).await;
    let mut blocker = plan_spec(&dataset, "blocker", 4096, "-(x*x + y*y)");
    blocker["planner"]["evaluation"] = json!("collocation");
    blocker["planner"]["max_iterations"] = json!(200);
    let blocker = app.submit(&blocker).await;
    app.wait_running(&blocker, WAIT).await;
    let plan = app
        .submit(&plan_spec(&dataset, "track", 256, "-(x*x + y*y)"))
        .await;

    // The page holds no data: it asks for the token first, and keeps it for the tab.
    b.open(&format!("{base}/ui#/datasets")).await;
    b.wait_for("#token-form", WAIT).await;
    assert_labelled(&b, "token").await;
    b.screenshot("token").await;
    let token = b.wait_for("#token", WAIT).await;
    token.send_keys(ADMIN).await.unwrap();
    b.wait_for("#token-submit", WAIT)
        .await
        .click()
        .await
        .unwrap();

    // Datasets.
    b.wait_count("tr.dataset-row", 1, WAIT).await;
    let stored = b
        .eval("return sessionStorage.getItem('causalnav.token');", vec![])
        .await;
    assert_eq!(stored, json!(ADMIN));
    assert_eq!(
        b.eval("return localStorage.length;", vec![]).await,
        json!(0),
        "the token must not outlive the tab"
    );
    assert_labelled(&b, "datasets").await;
    b.screenshot("datasets").await;

    // One dataset: counts, bounds and the coverage map, drawn with the API's numbers.
    b.open(&format!("{base}/ui#/datasets/{dataset}")).await;
    b.wait_count("table#action-counts tbody tr", 3, WAIT).await;
    let (_, cov) = app
        .get(&format!(
            "/v1/datasets/{dataset}/coverage?grid=24&points=2000"
        ))
        .await;
    let sampled = cov["points"].as_array().expect("coverage points").len();
    assert_eq!(sampled, 1500, "⌈3000/2000⌉ = 2: every other row");
    b.wait_count("svg#coverage-map rect.cell", 24 * 24, WAIT)
        .await;
    b.wait_count("svg#coverage-map circle.point", sampled, WAIT)
        .await;
    for option in ["min-ess", "undefined-share", "ess-0", "ess-1", "ess-2"] {
        assert_eq!(
            b.count(&format!("select#coverage-heat option[value='{option}']"))
                .await,
            1,
            "heat layer option {option}"
        );
    }
    let label = b
        .eval(
            "return document.querySelector('svg#coverage-map').getAttribute('aria-label');",
            vec![],
        )
        .await;
    assert!(label.as_str().is_some_and(|l| !l.is_empty()), "{label}");
    assert_labelled(&b, "dataset").await;
    b.screenshot("dataset").await;
    // The numbers behind the map are one click away.
    b.wait_for("#view button.show-numbers", WAIT)
        .await
        .click()
        .await
        .unwrap();
    b.wait_count("#view table.numbers tbody tr", 24 * 24, WAIT)
        .await;

    // Jobs: the list, then the running job cancelled from its page, live.
    b.open(&format!("{base}/ui#/jobs")).await;
    b.wait_count("tr.job-row", 2, WAIT).await;
    assert_labelled(&b, "jobs").await;
    b.screenshot("jobs").await;
    b.open(&format!("{base}/ui#/jobs/{blocker}")).await;
    b.wait_text("#job-status", "running", WAIT).await;
    b.wait_for("button#cancel-job:not([disabled])", WAIT)
        .await
        .click()
        .await
        .unwrap();
    b.wait_text("#job-status", "cancelled", Duration::from_secs(300))
        .await;
    assert_eq!(
        b.count("button#cancel-job:not([disabled])").await,
        0,
        "a cancelled job offers no cancel"
    );
    assert_eq!(app.job(&blocker).await["status"], "cancelled");
    b.screenshot("job-cancelled").await;

    // The queued plan runs next; its page follows it to 100% without a reload.
    b.open(&format!("{base}/ui#/jobs/{plan}")).await;
    b.wait_for("#job-status", WAIT).await;
    b.eval("window.__loaded = performance.timeOrigin;", vec![])
        .await;
    b.wait_text("#job-status", "succeeded", Duration::from_secs(300))
        .await;
    b.wait_text("#job-progress-text", "100%", WAIT).await;
    assert_eq!(
        b.eval(
            "return document.querySelector('progress#job-progress').value;",
            vec![]
        )
        .await,
        json!(1)
    );
    assert!(
        b.eval("return window.__loaded === performance.timeOrigin;", vec![])
            .await
            .as_bool()
            .unwrap_or(false),
        "the page reloaded instead of updating live"
    );
    let done = app.job(&plan).await;
    let iterations = done["result"]["iterations"].as_u64().unwrap() as usize;
    b.wait_count("svg.history-plot", 4, WAIT).await;
    assert!(b.text("#job-termination").await.len() > 3);
    let shown_at = b
        .eval("return Number(document.body.dataset.jobStatusAt);", vec![])
        .await
        .as_f64()
        .unwrap() as i64;
    let finished = epoch_ms(done["finished_at"].as_str().unwrap()).expect("an RFC 3339 time");
    println!(
        "live status latency: {} ms after the job row's finished_at ({iterations} iterations)",
        shown_at - finished
    );
    assert_labelled(&b, "job").await;
    b.screenshot("job").await;
    b.scroll_to("svg.history-plot").await;
    b.screenshot("job-history").await;

    // A second version of the policy, for the diff: another goal, and pessimism, so that the
    // support's rim beyond the logged states is unknown and masked.
    let mut v2_spec = plan_spec(&dataset, "track", 256, "-((x - 1)*(x - 1) + y*y)");
    v2_spec["planner"]["pessimism"] = json!({"n_min": 5, "kappa": 1.0});
    let second = app.plan(&v2_spec).await;
    assert_eq!(second["status"], "succeeded");

    // Policies.
    b.open(&format!("{base}/ui#/policies")).await;
    b.wait_count("tr.policy-row", 1, WAIT).await;
    assert_labelled(&b, "policies").await;
    b.screenshot("policies").await;
    b.open(&format!("{base}/ui#/policies/track")).await;
    b.wait_count("table#versions tbody tr", 2, WAIT).await;
    b.wait_count("svg#value-map rect.cell", 64 * 64, WAIT).await;
    b.wait_count("svg#policy-map rect.cell", 64 * 64, WAIT)
        .await;
    let at: Vec<String> = b
        .eval(
            "return [...document.querySelectorAll('input.slice-at')].map(e => e.value);",
            vec![],
        )
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    assert_eq!(at.len(), 1, "the one feature is the only other dimension");
    let slice = |version: u32| {
        let app = &app;
        let at = at.clone();
        async move {
            let (_, s) = app
                .get(&format!(
                    "/v1/policies/track/slice?version={version}&grid=64&at=0,0,{}",
                    at[0]
                ))
                .await;
            s
        }
    };
    let (v1, v2) = (slice(1).await, slice(2).await);
    let masked = |s: &Value| {
        s["out_of_support"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|m| m.as_bool() == Some(true))
            .count()
    };
    assert!(masked(&v2) > 0, "pessimism masks the rim beyond the data");
    assert_eq!(
        b.count("svg#policy-map rect.cell.masked-out, svg#policy-map rect.cell.masked-unknown")
            .await,
        masked(&v2),
        "masked cells on the policy map"
    );
    b.wait_count("svg#policy-map circle.support", 256, WAIT)
        .await;
    let changed = (0..64 * 64)
        .filter(|&k| v1["action"][k] != v2["action"][k])
        .count();
    assert!(
        changed > 0,
        "the two rewards must choose differently somewhere"
    );
    b.wait_for("select#diff-version", WAIT)
        .await
        .select_by_value("1")
        .await
        .unwrap();
    b.wait_count("svg#diff-map rect.cell", 64 * 64, WAIT).await;
    b.wait_count("svg#diff-map rect.cell.changed", changed, WAIT)
        .await;
    assert!(b.text("#diff-count").await.contains(&changed.to_string()));
    let drawn = b
        .eval(
            "return performance.getEntriesByName('map-drawn').length;",
            vec![],
        )
        .await;
    assert_eq!(drawn, json!(1), "one map-drawn mark per page load");
    assert_labelled(&b, "policy").await;
    b.screenshot("policy-diff").await;
    b.scroll_to("h1").await;
    b.screenshot("policy").await;

    // A failed job: its page says what went wrong (the reward is NaN wherever x < 0).
    let broken = app
        .submit(&plan_spec(&dataset, "broken", 64, "-(x*x) + math::ln(x)"))
        .await;
    b.open(&format!("{base}/ui#/jobs/{broken}")).await;
    b.wait_text("#job-status", "failed", Duration::from_secs(120))
        .await;
    let said = b.wait_for("#job-error", WAIT).await.text().await.unwrap();
    assert!(said.contains("evaluated to NaN"), "{said}");
    assert_eq!(b.count("button#cancel-job:not([disabled])").await, 0);
    b.screenshot("job-failed").await;

    // The moments explorer: three estimators per action at one point.
    b.open(&format!("{base}/ui#/moments/{dataset}")).await;
    b.wait_count("input.moments-coord", 3, WAIT).await;
    b.wait_for("button#moments-run", WAIT)
        .await
        .click()
        .await
        .unwrap();
    b.wait_count("table#moments-table tbody tr", 9, WAIT).await;
    assert_labelled(&b, "moments").await;
    b.screenshot("moments").await;

    let errors = console_errors(&b, &[]).await;
    assert!(errors.is_empty(), "console errors: {errors:#?}");
    assert_eq!(b.page_errors().await, json!([]));

    // A wrong token: the API answers 401 and the page says so.
    b.wait_for("#token-forget", WAIT)
        .await
        .click()
        .await
        .unwrap();
    b.wait_for("#token", WAIT)
        .await
        .send_keys("not-the-token-0123456789")
        .await
        .unwrap();
    b.wait_for("#token-submit", WAIT)
        .await
        .click()
        .await
        .unwrap();
    // The alert is in the page from the start, hidden and empty: wait for what it says.
    b.wait_text_containing("#auth-error", "401", WAIT).await;
    b.screenshot("auth-error").await;
    // The refused calls are the only console errors.
    let errors = console_errors(&b, &["401"]).await;
    assert!(errors.is_empty(), "console errors: {errors:#?}");

    b.close().await;
    app.finish().await;
}
