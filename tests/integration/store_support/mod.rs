//! Shared fixtures for the store and jobs suites: a fresh SQLite file per test, and, when
//! `TEST_DATABASE_URL` is set, a fresh PostgreSQL schema per test so tests run in parallel.
//! Every store of a test reads one `ManualClock`, so a lease expires when the test moves the
//! clock, not after a sleep.
#![allow(dead_code)]

use causalnav::store::{ManualClock, NewMap, PostgresStore, SqliteStore, Store};
use causalnav_core::estimate::{ActionSpec, DimKind, FeatureDim, Schema, StateDim, Transition};
use sqlx::postgres::PgConnectOptions;
use std::str::FromStr;
use std::sync::Arc;

/// Where a test's store lives.
pub enum Place {
    /// A SQLite file in a temporary directory.
    Sqlite(tempfile::TempDir),
    /// A schema of the PostgreSQL database at `url`.
    Postgres { url: String, schema: String },
}

/// A store for one test.
pub struct TestStore {
    /// The store under test.
    pub store: Arc<dyn Store>,
    /// The time every store of this test reads; it moves only when the test advances it.
    pub clock: Arc<ManualClock>,
    place: Place,
}

impl TestStore {
    /// A fresh SQLite file.
    pub async fn sqlite() -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let url = format!("sqlite:{}", dir.path().join("store.db").display());
        let clock = Arc::new(ManualClock::starting_now());
        let store = SqliteStore::connect_with_clock(&url, clock.clone())
            .await
            .expect("open sqlite");
        Self {
            store: Arc::new(store),
            clock,
            place: Place::Sqlite(dir),
        }
    }

    /// A fresh PostgreSQL schema, or `None` (after printing the skip line) without
    /// `TEST_DATABASE_URL`.
    pub async fn postgres(test: &str) -> Option<Self> {
        let Ok(url) = std::env::var("TEST_DATABASE_URL") else {
            println!("skipped: {test} (TEST_DATABASE_URL not set)");
            return None;
        };
        let schema = format!("t_{}", uuid::Uuid::new_v4().simple());
        let admin = sqlx::PgPool::connect(&url)
            .await
            .expect("connect to TEST_DATABASE_URL");
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE SCHEMA {schema}")))
            .execute(&admin)
            .await
            .expect("create schema");
        admin.close().await;
        let clock = Arc::new(ManualClock::starting_now());
        let store = Self::open_pg(&url, &schema, &clock).await;
        Some(Self {
            store,
            clock,
            place: Place::Postgres { url, schema },
        })
    }

    async fn open_pg(url: &str, schema: &str, clock: &Arc<ManualClock>) -> Arc<dyn Store> {
        let opts = PgConnectOptions::from_str(url)
            .expect("parse TEST_DATABASE_URL")
            .options([("search_path", schema)]);
        Arc::new(
            PostgresStore::connect_with_options(opts, clock.clone())
                .await
                .expect("open postgres"),
        )
    }

    /// A second, independent connection pool to the same database (as a second process would
    /// have), on the same clock.
    pub async fn reopen(&self) -> Arc<dyn Store> {
        match &self.place {
            Place::Sqlite(dir) => {
                let url = format!("sqlite:{}", dir.path().join("store.db").display());
                Arc::new(
                    SqliteStore::connect_with_clock(&url, self.clock.clone())
                        .await
                        .expect("reopen sqlite"),
                )
            }
            Place::Postgres { url, schema } => Self::open_pg(url, schema, &self.clock).await,
        }
    }

    /// Drop the PostgreSQL schema (SQLite's directory goes with the value).
    pub async fn cleanup(self) {
        if let Place::Postgres { url, schema } = &self.place {
            if let Ok(admin) = sqlx::PgPool::connect(url).await {
                let _ = sqlx::query(sqlx::AssertSqlSafe(format!("DROP SCHEMA {schema} CASCADE")))
                    .execute(&admin)
                    .await;
                admin.close().await;
            }
        }
    }
}

/// Generate `sqlite::<name>` and `postgres::<name>` tests from `async fn <name>(&TestStore)`.
#[macro_export]
macro_rules! store_suite {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let t = $crate::store_support::TestStore::sqlite().await;
                    super::$name(&t).await;
                    t.cleanup().await;
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let Some(t) = $crate::store_support::TestStore::postgres(
                        concat!("postgres::", stringify!($name)),
                    )
                    .await
                    else {
                        return;
                    };
                    super::$name(&t).await;
                    t.cleanup().await;
                }
            )*
        }
    };
}

/// The §5.1a example schema: pose (x, y, heading), friction, four actions with (v, w).
pub fn track_schema() -> Schema {
    let lin = |n: &str| StateDim {
        name: n.into(),
        kind: DimKind::Linear,
    };
    Schema {
        state: vec![
            lin("x"),
            lin("y"),
            StateDim {
                name: "heading".into(),
                kind: DimKind::Angle,
            },
        ],
        features: vec![FeatureDim::logged("friction")],
        action_params: vec!["v".into(), "w".into()],
        actions: [
            ("slow-left", 1.0, -1.0),
            ("slow-right", 1.0, 1.0),
            ("fast-left", 6.0, -1.0),
            ("fast-right", 6.0, 1.0),
        ]
        .iter()
        .map(|&(n, v, w)| ActionSpec {
            name: n.into(),
            params: vec![v, w],
        })
        .collect(),
        pose: Some(causalnav_core::estimate::Pose {
            x: "x".into(),
            y: "y".into(),
            heading: "heading".into(),
        }),
        map: None,
    }
}

/// Deterministic transitions: row i has exactly representable values and action i mod 4.
pub fn transitions(n: usize, with_propensity: bool) -> Vec<Transition> {
    (0..n)
        .map(|i| {
            let x = (i % 97) as f64 * 0.5;
            let y = (i % 13) as f64 * 0.25 - 1.0;
            let h = ((i % 7) as f64 - 3.0) * 0.125;
            Transition {
                episode: format!("run-{}", i / 50),
                t: (i % 50) as i64,
                state: vec![x, y, h],
                feature: vec![0.125 * (i % 8) as f64],
                action: i % 4,
                next_state: vec![x + 0.5, y - 0.25, h + 0.0625],
                propensity: with_propensity.then_some(0.25),
                reward: None,
                terminal: None,
            }
        })
        .collect()
}

/// NDJSON for transitions, actions by name on odd rows and by index on even rows.
pub fn ndjson(schema: &Schema, rows: &[Transition]) -> String {
    let mut out = String::new();
    for (i, t) in rows.iter().enumerate() {
        let action = if i % 2 == 1 {
            serde_json::Value::from(schema.actions[t.action].name.clone())
        } else {
            serde_json::Value::from(t.action)
        };
        let mut v = serde_json::json!({
            "episode": t.episode, "t": t.t, "state": t.state, "feature": t.feature,
            "action": action, "next_state": t.next_state,
        });
        if let Some(b) = t.propensity {
            v["propensity"] = b.into();
        }
        out.push_str(&v.to_string());
        out.push('\n');
    }
    out
}

/// A JSON array of the same objects as `ndjson`.
pub fn json_array(schema: &Schema, rows: &[Transition]) -> String {
    let body = ndjson(schema, rows);
    let lines: Vec<&str> = body.lines().collect();
    format!("[\n{}\n]", lines.join(",\n"))
}

/// CSV with the §5.1a header (plus `propensity` when the rows have one).
pub fn csv(schema: &Schema, rows: &[Transition]) -> String {
    let mut head: Vec<String> = vec!["episode".into(), "t".into()];
    head.extend(schema.state.iter().map(|d| d.name.clone()));
    head.extend(schema.features.iter().map(|d| d.name.clone()));
    head.push("action".into());
    head.extend(schema.state.iter().map(|d| format!("next_{}", d.name)));
    let prop = rows.first().is_some_and(|r| r.propensity.is_some());
    if prop {
        head.push("propensity".into());
    }
    let mut out = head.join(",") + "\n";
    for t in rows {
        let mut f: Vec<String> = vec![format!("\"{}\"", t.episode), t.t.to_string()];
        f.extend(t.state.iter().map(|v| v.to_string()));
        f.extend(t.feature.iter().map(|v| v.to_string()));
        f.push(schema.actions[t.action].name.clone());
        f.extend(t.next_state.iter().map(|v| v.to_string()));
        if let Some(b) = t.propensity {
            f.push(b.to_string());
        }
        out.push_str(&f.join(","));
        out.push('\n');
    }
    out
}

/// A body stream of `body` in frames of `frame` bytes, as a client would send it.
pub fn body_stream(
    body: String,
    frame: usize,
) -> impl futures::Stream<Item = Result<bytes::Bytes, std::io::Error>> + Send {
    let bytes = bytes::Bytes::from(body);
    let frames: Vec<_> = (0..bytes.len())
        .step_by(frame.max(1))
        .map(|i| Ok(bytes.slice(i..(i + frame).min(bytes.len()))))
        .collect();
    futures::stream::iter(frames)
}

/// What an import into a fresh dataset gave: the report or the refusal, and the rows stored.
pub type Imported = (
    Result<causalnav::ingest::IngestReport, causalnav::ingest::IngestError>,
    causalnav_core::estimate::Dataset,
);

/// The pose (x, y, yaw) of the importers' schemas, for the map-derived features.
pub fn xy_yaw_pose() -> causalnav_core::estimate::Pose {
    causalnav_core::estimate::Pose {
        x: "x".into(),
        y: "y".into(),
        heading: "yaw".into(),
    }
}

/// Upload `body` in `frame`-byte pieces, with the upload route's `query`, into a fresh SQLite
/// dataset of `schema`: the ingest's result, and the rows the store holds after it (none when
/// it refused the upload).
pub async fn ingest_in_pieces(
    schema: &Schema,
    content_type: &str,
    query: &str,
    body: &[u8],
    frame: usize,
) -> Imported {
    ingest_with_map(schema, None, content_type, query, body, frame).await
}

/// [`ingest_in_pieces`] into a dataset whose schema derives features from `map`, stored first
/// as `plane@1` (docs/design.md §2.2).
pub async fn ingest_with_map(
    schema: &Schema,
    map: Option<&causalnav_core::terrain::ElevationMap>,
    content_type: &str,
    query: &str,
    body: &[u8],
    frame: usize,
) -> Imported {
    let t = TestStore::sqlite().await;
    let mut schema = schema.clone();
    if let Some(map) = map {
        t.store
            .put_map(NewMap {
                name: "plane",
                map,
                sha256: "-",
            })
            .await
            .expect("put the map");
        schema.map = Some("plane@1".into());
    }
    let info = t
        .store
        .create_dataset("import", &schema)
        .await
        .expect("create");
    let pieces: Vec<Result<bytes::Bytes, std::io::Error>> = body
        .chunks(frame)
        .map(|c| Ok(bytes::Bytes::copy_from_slice(c)))
        .collect();
    let result = causalnav::ingest::ingest_with_query(
        t.store.as_ref(),
        info.id,
        Some(content_type),
        Some(query),
        futures::stream::iter(pieces),
        None,
        u64::MAX,
    )
    .await;
    let loaded = t.store.load_dataset(info.id).await.expect("load");
    t.cleanup().await;
    (result, loaded)
}
