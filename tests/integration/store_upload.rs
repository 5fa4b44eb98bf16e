//! Streaming uploads into the store (docs/design.md §5.1): round trips in all three formats, malformed
//! rows rejected atomically with row and column, idempotent retries and the size limit. Every
//! test runs on SQLite and, with TEST_DATABASE_URL, on PostgreSQL.
use crate::store_support;

use causalnav::ingest::{ingest, IngestError, RowReason};
use causalnav::store::{Store, StoreError};
use causalnav_core::estimate::{Dataset, Transition};
use store_support::*;
use uuid::Uuid;

const NDJSON: &str = "application/x-ndjson";

async fn upload(
    store: &dyn Store,
    id: Uuid,
    content_type: &str,
    body: String,
    key: Option<&str>,
    limit: u64,
) -> Result<causalnav::ingest::IngestReport, IngestError> {
    ingest(
        store,
        id,
        Some(content_type),
        body_stream(body, 1500),
        key,
        limit,
    )
    .await
}

/// Upload the same 10k rows (three chunks) in one format and read them back exactly.
async fn round_trip(
    t: &TestStore,
    content_type: &str,
    encode: fn(&causalnav_core::estimate::Schema, &[Transition]) -> String,
) {
    let schema = track_schema();
    let info = t.store.create_dataset("logs", &schema).await.unwrap();
    let rows = transitions(10_000, true);
    let report = upload(
        t.store.as_ref(),
        info.id,
        content_type,
        encode(&schema, &rows),
        None,
        u64::MAX,
    )
    .await
    .unwrap();
    assert_eq!((report.inserted, report.total), (10_000, 10_000));
    assert!(!report.idempotent_replay);
    assert_eq!(report.inserted_per_action, vec![2500; 4]);

    let got = t.store.get_dataset(info.id).await.unwrap();
    assert_eq!(got.rows, 10_000);
    assert_eq!(got.action_counts, vec![2500; 4]);
    assert_eq!(got.propensity_rows, 10_000);
    // x ranges over 0..=48 (state) and 0.5..=48.5 (next state); friction over 0..=0.875.
    assert_eq!(got.bounds.state[0], [0.0, 48.5]);
    assert_eq!(got.bounds.state[1], [-1.25, 2.0]);
    assert_eq!(got.bounds.feature, vec![[0.0, 0.875]]);
    // 72 bytes of columns per row plus one propensity: compact, not a row per number.
    assert!(
        got.size_bytes >= 10_000 * 80 && got.size_bytes < 10_000 * 90,
        "{}",
        got.size_bytes
    );

    let loaded = t.store.load_dataset(info.id).await.unwrap();
    assert_eq!(loaded, Dataset::from_transitions(schema, &rows).unwrap());
}

async fn ndjson_round_trip(t: &TestStore) {
    round_trip(t, NDJSON, ndjson).await;
}

async fn csv_round_trip(t: &TestStore) {
    round_trip(t, "text/csv; charset=utf-8", csv).await;
}

async fn json_array_round_trip(t: &TestStore) {
    round_trip(t, "application/json", json_array).await;
}

/// A corrupted line, the column its error must name, and the reason it must give.
type BadLineCase<'a> = (String, &'a str, fn(&RowReason) -> bool);

/// Each malformed row sits at row 5000, after the first chunk was already written: the error
/// names the row and column and the dataset is exactly as before.
async fn malformed_uploads_change_nothing(t: &TestStore) {
    let schema = track_schema();
    let info = t.store.create_dataset("logs", &schema).await.unwrap();
    let good = transitions(100, false);
    upload(
        t.store.as_ref(),
        info.id,
        NDJSON,
        ndjson(&schema, &good),
        None,
        u64::MAX,
    )
    .await
    .unwrap();

    let rows = transitions(6000, false);
    let body = ndjson(&schema, &rows);
    let lines: Vec<&str> = body.lines().collect();
    let with_row_5000 = |bad: &str| {
        let mut l = lines.clone();
        l[4999] = bad;
        l.join("\n") + "\n"
    };
    let line = lines[4999];
    let cases: Vec<BadLineCase> = vec![
        (
            line.replacen("\"state\":[", "\"state\":[\"zero\",", 1),
            "state",
            |r| matches!(r, RowReason::BadNumber { .. }),
        ),
        (
            line.replacen("\"state\":[", "\"state\":[NaN,", 1),
            "state",
            |r| matches!(r, RowReason::NonFinite { .. }),
        ),
        (
            line.replacen("\"feature\":[", "\"feature\":[1.0,", 1),
            "feature",
            |r| {
                matches!(
                    r,
                    RowReason::WrongDimension {
                        expected: 1,
                        got: 2
                    }
                )
            },
        ),
        (
            line.replacen("\"action\":\"fast-right\"", "\"action\":\"reverse\"", 1),
            "action",
            |r| matches!(r, RowReason::UnknownAction { .. }),
        ),
        (line[..line.len() / 2].to_string(), "", |r| {
            matches!(r, RowReason::Truncated { .. })
        }),
    ];
    for (bad, column, reason) in cases {
        let err = upload(
            t.store.as_ref(),
            info.id,
            NDJSON,
            with_row_5000(&bad),
            None,
            u64::MAX,
        )
        .await
        .unwrap_err();
        let IngestError::Row(e) = err else {
            panic!("expected a row error for {bad}, got {err:?}");
        };
        assert_eq!(e.row, 5000, "{e}");
        assert!(reason(&e.reason), "{e}");
        if !column.is_empty() {
            assert_eq!(e.column, column, "{e}");
        }
        let after = t.store.get_dataset(info.id).await.unwrap();
        assert_eq!(after.rows, 100);
        assert_eq!(after.action_counts, vec![25; 4]);
        assert_eq!(t.store.load_dataset(info.id).await.unwrap().len, 100);
    }

    // A CSV row with a bad number names the header's column.
    let mut csv_body = csv(&schema, &rows[..10]);
    csv_body = csv_body.replacen("\n\"run-0\",3,1.5,", "\n\"run-0\",3,1.5e,", 1);
    let err = upload(
        t.store.as_ref(),
        info.id,
        "text/csv",
        csv_body,
        None,
        u64::MAX,
    )
    .await
    .unwrap_err();
    let IngestError::Row(e) = err else {
        panic!("expected a row error, got {err:?}");
    };
    assert_eq!((e.row, e.column.as_str()), (4, "x"));
    assert_eq!(t.store.get_dataset(info.id).await.unwrap().rows, 100);
}

async fn idempotent_retry_stores_once(t: &TestStore) {
    let schema = track_schema();
    let a = t.store.create_dataset("a", &schema).await.unwrap();
    let b = t.store.create_dataset("b", &schema).await.unwrap();
    let body = ndjson(&schema, &transitions(300, false));
    let first = upload(
        t.store.as_ref(),
        a.id,
        NDJSON,
        body.clone(),
        Some("k-1"),
        u64::MAX,
    )
    .await
    .unwrap();
    let retry = upload(
        t.store.as_ref(),
        a.id,
        NDJSON,
        body.clone(),
        Some("k-1"),
        u64::MAX,
    )
    .await
    .unwrap();
    assert!(!first.idempotent_replay && retry.idempotent_replay);
    assert_eq!((retry.inserted, retry.total), (300, 300));
    assert_eq!(t.store.get_dataset(a.id).await.unwrap().rows, 300);
    let other_key = upload(
        t.store.as_ref(),
        a.id,
        NDJSON,
        body.clone(),
        Some("k-2"),
        u64::MAX,
    )
    .await
    .unwrap();
    assert_eq!(other_key.total, 600);
    // Keys are per dataset.
    let on_b = upload(t.store.as_ref(), b.id, NDJSON, body, Some("k-1"), u64::MAX)
        .await
        .unwrap();
    assert!(!on_b.idempotent_replay);
    assert_eq!(t.store.get_dataset(b.id).await.unwrap().rows, 300);
}

async fn failed_upload_does_not_consume_its_key(t: &TestStore) {
    let schema = track_schema();
    let d = t.store.create_dataset("a", &schema).await.unwrap();
    let good = ndjson(&schema, &transitions(10, false));
    let bad = good.replacen("\"t\":0", "\"t\":\"zero\"", 1);
    assert!(
        upload(t.store.as_ref(), d.id, NDJSON, bad, Some("k"), u64::MAX)
            .await
            .is_err()
    );
    let ok = upload(t.store.as_ref(), d.id, NDJSON, good, Some("k"), u64::MAX)
        .await
        .unwrap();
    assert!(!ok.idempotent_replay);
    assert_eq!(ok.total, 10);
}

async fn size_limit_rejects_and_stores_nothing(t: &TestStore) {
    let schema = track_schema();
    let d = t.store.create_dataset("a", &schema).await.unwrap();
    let body = ndjson(&schema, &transitions(8000, false));
    let len = body.len() as u64;
    let err = upload(t.store.as_ref(), d.id, NDJSON, body.clone(), None, len - 1)
        .await
        .unwrap_err();
    assert!(
        matches!(err, IngestError::TooLarge { limit } if limit == len - 1),
        "{err:?}"
    );
    assert_eq!(t.store.get_dataset(d.id).await.unwrap().rows, 0);
    let ok = upload(t.store.as_ref(), d.id, NDJSON, body, None, len)
        .await
        .unwrap();
    assert_eq!(ok.total, 8000);
}

async fn unknown_dataset_and_empty_body(t: &TestStore) {
    let missing = Uuid::new_v4();
    let err = upload(
        t.store.as_ref(),
        missing,
        NDJSON,
        "{}\n".into(),
        None,
        u64::MAX,
    )
    .await
    .unwrap_err();
    assert!(
        matches!(
            err,
            IngestError::Store(StoreError::NotFound {
                what: "dataset",
                ..
            })
        ),
        "{err:?}"
    );
    let d = t.store.create_dataset("a", &track_schema()).await.unwrap();
    let err = upload(
        t.store.as_ref(),
        d.id,
        NDJSON,
        "\n\n".into(),
        None,
        u64::MAX,
    )
    .await
    .unwrap_err();
    assert!(matches!(err, IngestError::Empty), "{err:?}");
    let err = upload(
        t.store.as_ref(),
        d.id,
        "text/plain",
        "x".into(),
        None,
        u64::MAX,
    )
    .await
    .unwrap_err();
    assert!(
        matches!(err, IngestError::UnsupportedMediaType { .. }),
        "{err:?}"
    );
}

store_suite!(
    ndjson_round_trip,
    csv_round_trip,
    json_array_round_trip,
    malformed_uploads_change_nothing,
    idempotent_retry_stores_once,
    failed_upload_does_not_consume_its_key,
    size_limit_rejects_and_stores_nothing,
    unknown_dataset_and_empty_body,
);
