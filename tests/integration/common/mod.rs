//! The test app builder: a real server on ephemeral loopback ports over a fresh SQLite file, and
//! real clients (reqwest for REST through [`RestClient`], the generated tonic client for gRPC).
#![allow(dead_code)]

pub mod eventually;

use std::cell::RefCell;
use std::ops::{ControlFlow, Deref};
use std::path::PathBuf;
use std::time::Duration;

use causalnav::proto::planner_client::PlannerClient;
use causalnav::serve::{self, RunningServer, ServeConfig};
pub use eventually::*;
use reqwest::{Method, StatusCode};
use serde_json::{json, Value};
use tonic::transport::Channel;

/// The admin token every test server accepts.
pub const ADMIN: &str = "test-admin-token-0123456789";
/// The robot token every test server accepts.
pub const ROBOT: &str = "test-robot-token-0123456789";
/// The NDJSON content type.
pub const NDJSON: &str = "application/x-ndjson";

/// A REST client for one server: its base URL, the bearer token it sends (admin unless
/// [`token`](Self::token) chose another) and a reqwest client. Every call answers the status and
/// the JSON body (`Null` when the body is not JSON).
#[derive(Clone)]
pub struct RestClient {
    pub http: reqwest::Client,
    pub base: String,
    token: Option<String>,
}

impl RestClient {
    /// An admin client for the server at `base` (`http://host:port`).
    pub fn new(base: impl Into<String>) -> Self {
        Self {
            http: reqwest::Client::new(),
            base: base.into(),
            token: Some(ADMIN.into()),
        }
    }

    /// The same client sending `token` instead (`None`: no `Authorization` header).
    pub fn token(&self, token: Option<&str>) -> Self {
        Self {
            token: token.map(str::to_owned),
            ..self.clone()
        }
    }

    /// A request to `path` with this client's token, for what the helpers below do not cover.
    pub fn request(&self, method: Method, path: &str) -> reqwest::RequestBuilder {
        let req = self.http.request(method, format!("{}{}", self.base, path));
        match &self.token {
            Some(t) => req.bearer_auth(t),
            None => req,
        }
    }

    async fn send(req: reqwest::RequestBuilder) -> (StatusCode, Value) {
        let resp = req.send().await.expect("request");
        let status = resp.status();
        (status, resp.json().await.unwrap_or(Value::Null))
    }

    /// `GET path`.
    pub async fn get(&self, path: &str) -> (StatusCode, Value) {
        Self::send(self.request(Method::GET, path)).await
    }

    /// `POST path` with a JSON body.
    pub async fn post(&self, path: &str, body: &Value) -> (StatusCode, Value) {
        Self::send(self.request(Method::POST, path).json(body)).await
    }

    /// Upload a raw body with a content type and an optional idempotency key.
    pub async fn upload(
        &self,
        dataset: &str,
        content_type: &str,
        body: impl Into<reqwest::Body>,
        key: Option<&str>,
    ) -> (StatusCode, Value) {
        let mut req = self
            .request(Method::POST, &format!("/v1/datasets/{dataset}/transitions"))
            .header("content-type", content_type)
            .body(body);
        if let Some(k) = key {
            req = req.header("idempotency-key", k);
        }
        Self::send(req).await
    }

    /// Create the small test dataset and return its id.
    pub async fn create_dataset(&self) -> String {
        let (status, body) = self.post("/v1/datasets", &schema_body()).await;
        assert_eq!(status, StatusCode::CREATED, "{body}");
        body["id"].as_str().expect("dataset id").to_owned()
    }

    /// The dataset's transition count.
    pub async fn count(&self, dataset: &str) -> u64 {
        let (status, body) = self.get(&format!("/v1/datasets/{dataset}")).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        body["count"].as_u64().expect("count")
    }

    /// Create a dataset, upload `rows` seeded transitions, return the dataset id.
    pub async fn dataset_with(&self, rows: usize, seed: u64) -> String {
        let id = self.create_dataset().await;
        let (s, b) = self
            .upload(&id, NDJSON, ndjson(&transitions(rows, seed)), None)
            .await;
        assert_eq!(s, StatusCode::CREATED, "{b}");
        id
    }

    /// Submit a job spec; returns the job id.
    pub async fn submit(&self, spec: &Value) -> String {
        let (s, b) = self.post("/v1/jobs", spec).await;
        assert_eq!(s, StatusCode::ACCEPTED, "{b}");
        b["id"].as_str().expect("job id").to_owned()
    }

    /// The job as `GET /v1/jobs/{job}` shows it.
    pub async fn job(&self, job: &str) -> Value {
        let (status, body) = self.get(&format!("/v1/jobs/{job}")).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        body
    }

    /// Poll a job until it reaches a terminal status; returns every observed body.
    pub async fn wait_job(&self, job: &str, timeout: Duration) -> Vec<Value> {
        let seen = RefCell::new(Vec::new());
        let seen_ref = &seen;
        // Every 25 ms: the lifecycle tests look at the states seen on the way.
        eventually_every(
            format!("job {job} to finish"),
            timeout,
            Duration::from_millis(25),
            || async move {
                let body = self.job(job).await;
                seen_ref.borrow_mut().push(body.clone());
                match body["status"].as_str() {
                    Some("succeeded" | "failed" | "cancelled") => ControlFlow::Break(()),
                    _ => ControlFlow::Continue(body),
                }
            },
        )
        .await;
        seen.into_inner()
    }

    /// Poll a queued job until a worker runs it; any status but `queued` or `running` fails.
    pub async fn wait_running(&self, job: &str, timeout: Duration) {
        eventually(
            format!("job {job} to start running"),
            timeout,
            || async move {
                let body = self.job(job).await;
                if body["status"] == "running" {
                    return ControlFlow::Break(());
                }
                assert_eq!(body["status"], "queued", "{body}");
                ControlFlow::Continue(body)
            },
        )
        .await
    }

    /// Wait until every job of `jobs` has succeeded (failing at once on a failed or cancelled
    /// one) and return their final bodies, in order.
    pub async fn wait_all_succeeded(&self, jobs: &[String], timeout: Duration) -> Vec<Value> {
        eventually_every(
            "every job to succeed",
            timeout,
            Duration::from_millis(100),
            || async move {
                let mut finished = Vec::new();
                for job in jobs {
                    let j = self.job(job).await;
                    if j["status"] != "succeeded" {
                        assert!(j["status"] == "queued" || j["status"] == "running", "{j}");
                        return ControlFlow::Continue(j);
                    }
                    finished.push(j);
                }
                ControlFlow::Break(finished)
            },
        )
        .await
    }

    /// Submit a plan job and wait for it to succeed.
    pub async fn plan(&self, spec: &Value) -> Value {
        let job = self.submit(spec).await;
        let seen = self.wait_job(&job, Duration::from_secs(300)).await;
        let last = seen.last().unwrap().clone();
        assert_eq!(last["status"], "succeeded", "{last}");
        last
    }

    /// Every job still queued or running, one line each.
    pub async fn unfinished_jobs(&self) -> Vec<String> {
        let mut out = Vec::new();
        for status in ["queued", "running"] {
            let (s, list) = self
                .get(&format!("/v1/jobs?status={status}&limit=1000"))
                .await;
            assert_eq!(s, StatusCode::OK, "{list}");
            for j in list.as_array().expect("a job list") {
                let text = |key: &str| j[key].as_str().unwrap_or_default().to_owned();
                out.push(format!(
                    "{} ({} job, {}, stage {}, progress {})",
                    text("id"),
                    text("kind"),
                    text("status"),
                    text("stage"),
                    j["progress"]
                ));
            }
        }
        out
    }
}

/// A running server and the temporary directory holding its SQLite file. It derefs to its admin
/// [`RestClient`] (`app.get(..)`, `app.submit(..)`).
///
/// A test ends with [`finish`](Self::finish), which fails if any job is still queued or running
/// (a job a test forgot to wait for, or one that never ends), and then shuts down gracefully.
/// [`stop`](Self::stop) hands the file to a restart instead: the queue is checked by the app
/// that ends the file's life. A test that means to leave jobs unfinished says why with
/// [`finish_with_jobs_left`](Self::finish_with_jobs_left). Dropped without any of these (an
/// early `return`, a forgotten `finish`), the app reads the queue from its SQLite file and fails
/// the same way; it does not add a panic to a test that is already panicking.
pub struct TestApp {
    server: Option<RunningServer>,
    dir: Option<tempfile::TempDir>,
    database_url: String,
    /// The admin REST client.
    pub rest: RestClient,
    pub grpc: String,
    ended: bool,
}

impl Deref for TestApp {
    type Target = RestClient;
    fn deref(&self) -> &RestClient {
        &self.rest
    }
}

/// A server config with the test tokens on a SQLite file inside `dir`.
pub fn config_in(dir: &std::path::Path) -> ServeConfig {
    let mut c = ServeConfig::ephemeral(sqlite_url(dir));
    c.admin_tokens = vec![ADMIN.into()];
    c.robot_tokens = vec![ROBOT.into()];
    c.policy_refresh_ms = 100;
    c.lease_seconds = 5.0;
    c.shutdown_grace_seconds = 10.0;
    c
}

/// The SQLite URL of the test database in `dir`.
pub fn sqlite_url(dir: &std::path::Path) -> String {
    format!("sqlite:{}", db_path(dir).display())
}

/// The SQLite file in `dir`.
pub fn db_path(dir: &std::path::Path) -> PathBuf {
    dir.join("causalnav.db")
}

impl TestApp {
    /// A fresh server with default test settings.
    pub async fn start() -> Self {
        Self::start_with(|_| {}).await
    }

    /// A fresh server after `tweak` adjusts the config.
    pub async fn start_with(tweak: impl FnOnce(&mut ServeConfig)) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut config = config_in(dir.path());
        tweak(&mut config);
        Self::start_in(dir, config).await
    }

    /// A server on an existing directory (restart tests).
    pub async fn start_in(dir: tempfile::TempDir, config: ServeConfig) -> Self {
        serve::init_logging(serve::LogFormat::Text, "warn");
        let database_url = config.database_url.clone();
        let server = serve::start(config).await.expect("server starts");
        let rest = RestClient::new(server.rest_url());
        let grpc = server.grpc_url();
        Self {
            server: Some(server),
            dir: Some(dir),
            database_url,
            rest,
            grpc,
            ended: false,
        }
    }

    /// End the test: fail naming every job still queued or running, after a graceful shutdown
    /// (which hands running jobs back, so the failure is not held up by them).
    pub async fn finish(mut self) {
        self.ended = true;
        let left = self.rest.unfinished_jobs().await;
        self.shutdown().await;
        assert!(
            left.is_empty(),
            "the test ended with {} job(s) still queued or running (wait for them, or end with \
             finish_with_jobs_left(reason)):\n  {}",
            left.len(),
            left.join("\n  ")
        );
    }

    /// End a test that leaves jobs queued or running on purpose, saying why; shuts down
    /// gracefully without checking the queue.
    pub async fn finish_with_jobs_left(mut self, reason: &str) {
        self.ended = true;
        let left = self.rest.unfinished_jobs().await;
        eprintln!(
            "leaving {} job(s) unfinished ({reason}):\n  {}",
            left.len(),
            left.join("\n  ")
        );
        self.shutdown().await;
    }

    /// Stop gracefully and give back the directory, for a restart on the same file; the app
    /// started on it checks the queue when it finishes.
    #[must_use = "a restart takes the directory over; a test that ends here calls finish()"]
    pub async fn stop(mut self) -> tempfile::TempDir {
        self.ended = true;
        self.shutdown().await;
        self.dir.take().expect("directory")
    }

    async fn shutdown(&mut self) {
        if let Some(s) = self.server.take() {
            s.shutdown().await.expect("clean shutdown");
        }
    }

    /// A gRPC channel to the server.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.grpc.clone())
            .expect("uri")
            .connect()
            .await
            .expect("grpc connect")
    }

    /// A Planner client (no token; add one per request with [`with_token`]).
    pub async fn planner(&self) -> PlannerClient<Channel> {
        PlannerClient::new(self.channel().await)
    }

    /// The running server's core (to read the store directly in assertions).
    pub fn service(&self) -> &causalnav::service::Service {
        self.server.as_ref().expect("server running").service()
    }
}

impl Drop for TestApp {
    fn drop(&mut self) {
        if self.ended || std::thread::panicking() {
            return;
        }
        // The server's tasks run on the test's runtime, which is blocked here: read the queue
        // from the file on a runtime of our own (WAL readers never wait for the writer).
        let url = self.database_url.clone();
        let left = std::thread::spawn(move || unfinished_in_file(&url))
            .join()
            .unwrap_or_else(|_| Err("the queue check panicked".into()));
        match left {
            Ok(left) if left.is_empty() => {}
            Ok(left) => panic!(
                "TestApp dropped with {} job(s) still queued or running (wait for them, end \
                 with finish(), or with finish_with_jobs_left(reason)):\n  {}",
                left.len(),
                left.join("\n  ")
            ),
            Err(e) => {
                panic!("TestApp dropped without finish(), and its job queue cannot be read: {e}")
            }
        }
    }
}

/// The jobs still queued or running in the SQLite database at `url`, read on a fresh runtime.
fn unfinished_in_file(url: &str) -> Result<Vec<String>, String> {
    use sqlx::sqlite::{SqliteConnectOptions, SqliteConnection};
    use sqlx::Connection;
    use std::str::FromStr;
    if !url.starts_with("sqlite:") {
        return Err(format!(
            "{url} is not a SQLite file; end the test with finish()"
        ));
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    runtime
        .block_on(async {
            let options = SqliteConnectOptions::from_str(url)?.read_only(true);
            let mut conn = SqliteConnection::connect_with(&options).await?;
            let rows: Vec<(String, String, String, String, f64)> = sqlx::query_as(
                "SELECT id, kind, status, stage, progress FROM jobs \
                 WHERE status IN ('queued', 'running') ORDER BY created_ms",
            )
            .fetch_all(&mut conn)
            .await?;
            conn.close().await?;
            Ok(rows
                .into_iter()
                .map(|(id, kind, status, stage, progress)| {
                    format!("{id} ({kind} job, {status}, stage {stage}, progress {progress})")
                })
                .collect())
        })
        .map_err(|e: sqlx::Error| e.to_string())
}

/// Attach `Bearer token` to a tonic request.
pub fn with_token<T>(msg: T, token: &str) -> tonic::Request<T> {
    let mut req = tonic::Request::new(msg);
    req.metadata_mut().insert(
        "authorization",
        format!("Bearer {token}").parse().expect("ascii token"),
    );
    req
}

/// The test schema: a 2-D state (x, y), one feature (friction) and 3 actions on (v, w).
pub fn schema_body() -> Value {
    json!({
        "name": "unit-track",
        "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"}],
        "features": [{"name": "friction"}],
        "action_params": ["vx", "vy"],
        "actions": [
            {"name": "left", "params": [-1.0, 0.0]},
            {"name": "stay", "params": [0.0, 0.0]},
            {"name": "right", "params": [1.0, 0.0]}
        ]
    })
}

/// Deterministic test transitions: a drift by the action's vx with a small seeded wobble.
pub fn transitions(n: usize, seed: u64) -> Vec<Value> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / ((1u64 << 53) as f64)
    };
    (0..n)
        .map(|i| {
            let x = 4.0 * next() - 2.0;
            let y = 4.0 * next() - 2.0;
            let a = (next() * 3.0) as usize % 3;
            let vx = [-1.0, 0.0, 1.0][a];
            json!({
                "episode": format!("ep-{}", i / 50),
                "t": (i % 50) as i64,
                "state": [x, y],
                "feature": [0.5 + 0.4 * next()],
                "action": a,
                "next_state": [x + 0.1 * vx + 0.01 * (next() - 0.5), y + 0.01 * (next() - 0.5)],
            })
        })
        .collect()
}

/// Transitions as NDJSON.
pub fn ndjson(rows: &[Value]) -> String {
    rows.iter().map(|r| format!("{r}\n")).collect()
}

/// Transitions as CSV with the §5.1a header.
pub fn csv(rows: &[Value]) -> String {
    let mut out = String::from("episode,t,x,y,friction,action,next_x,next_y\n");
    for r in rows {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            r["episode"].as_str().unwrap(),
            r["t"],
            r["state"][0],
            r["state"][1],
            r["feature"][0],
            r["action"],
            r["next_state"][0],
            r["next_state"][1]
        ));
    }
    out
}

/// A small plan job on `dataset`: DR estimator, `n` grid supporting states, a reward that
/// prefers the origin, a constant feature.
pub fn plan_spec(dataset: &str, publish_as: &str, n: usize, expr: &str) -> Value {
    json!({
        "kind": "plan",
        "dataset": dataset,
        "publish_as": publish_as,
        "estimator": {"estimator": "dr", "k": 32, "k_reg": 8},
        "planner": {
            "support": {"layout": "grid", "n": n},
            "gamma": 0.9,
            "max_iterations": 20,
            "reward": {"kind": "expression", "expr": expr}
        },
        "feature": {"kind": "constant", "value": [0.7]}
    })
}

/// A deterministic set of query states inside `[-r, r]²`.
pub fn query_states(n: usize, r: f64, seed: u64) -> Vec<Vec<f64>> {
    let mut s = seed ^ 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| vec![r * (2.0 * next() - 1.0), r * (2.0 * next() - 1.0)])
        .collect()
}

/// A `causalnav serve` child process of the real binary, with its parsed listen addresses.
pub struct ServeProcess {
    pub child: std::process::Child,
    /// An admin client for its REST listener.
    pub rest: RestClient,
    pub grpc: String,
}

impl ServeProcess {
    /// Spawn `causalnav serve` with JSON logs and the test tokens, and wait for its
    /// "causalnav serving" line to learn the ephemeral ports.
    pub fn spawn(database_url: &str, extra: &[&str]) -> Self {
        use std::io::{BufRead, BufReader};
        use std::process::{Command, Stdio};
        let mut child = Command::new(env!("CARGO_BIN_EXE_causalnav"))
            .args([
                "serve",
                "--database-url",
                database_url,
                "--rest-addr",
                "127.0.0.1:0",
                "--grpc-addr",
                "127.0.0.1:0",
                "--admin-token",
                ADMIN,
                "--robot-token",
                ROBOT,
                "--log-format",
                "json",
                "--policy-refresh-ms",
                "100",
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn causalnav serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let (rest, grpc) = loop {
            let line = lines
                .next()
                .expect("serve exited before listening")
                .expect("read serve output");
            let Ok(v) = serde_json::from_str::<Value>(&line) else {
                continue;
            };
            if v["message"] == "causalnav serving" {
                break (
                    format!("http://{}", v["rest_addr"].as_str().expect("rest_addr")),
                    format!("http://{}", v["grpc_addr"].as_str().expect("grpc_addr")),
                );
            }
        };
        // Keep draining the child's output so it never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines.by_ref() {});
        Self {
            child,
            rest: RestClient::new(rest),
            grpc,
        }
    }

    /// SIGKILL: no shutdown code runs.
    pub fn kill(mut self) {
        self.child.kill().expect("kill");
        self.child.wait().expect("reap");
    }

    /// SIGTERM and wait for a clean exit.
    pub fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("send SIGTERM");
        self.child.wait().expect("reap")
    }
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A fresh PostgreSQL schema on `TEST_DATABASE_URL` for a test of real server processes, and
/// the URL that puts them in it. `None` (after printing the skip line naming `test`) when the
/// variable is not set.
pub struct PgSchema {
    admin: sqlx::PgPool,
    name: String,
    /// The database URL with `search_path` set to the schema.
    pub url: String,
}

impl PgSchema {
    /// Create the schema, or say that `test` is skipped.
    pub async fn create(test: &str) -> Option<Self> {
        let Ok(base) = std::env::var("TEST_DATABASE_URL") else {
            println!("skipped: {test} (TEST_DATABASE_URL not set)");
            return None;
        };
        let name = format!("api_{}", uuid::Uuid::new_v4().simple());
        let admin = sqlx::PgPool::connect(&base).await.expect("connect");
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE SCHEMA {name}")))
            .execute(&admin)
            .await
            .expect("create schema");
        let sep = if base.contains('?') { '&' } else { '?' };
        let url = format!("{base}{sep}options[search_path]={name}");
        Some(Self { admin, name, url })
    }

    /// Drop the schema (the servers on it must have stopped).
    pub async fn drop_schema(self) {
        let _ = sqlx::query(sqlx::AssertSqlSafe(format!(
            "DROP SCHEMA {} CASCADE",
            self.name
        )))
        .execute(&self.admin)
        .await;
    }
}
