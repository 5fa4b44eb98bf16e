//! `causalnav upload`: stream a file of transitions into a dataset over REST, with a progress
//! bar, an idempotency key derived from the file's content, and the server's refusal printed as
//! a person reads it (docs/design.md §5.1, "The command-line uploader").
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::{Args, ValueEnum};
use futures::StreamExt;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::Value;

use crate::ingest::IngestReport;
use sha2::{Digest, Sha256};
use thiserror::Error;
use tokio::io::AsyncReadExt;
use tokio_util::io::ReaderStream;

/// An upload format the server reads (docs/design.md §5.1a).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FileFormat {
    /// One JSON object per line (`.ndjson`, `.jsonl`).
    Ndjson,
    /// A header row, then one transition per row (`.csv`).
    Csv,
    /// One JSON array of transition objects (`.json`).
    Json,
    /// A ROS 2 bag: MCAP with CDR pose and command messages (`.mcap`, docs/design.md §5.1d).
    Mcap,
    /// A Parquet file of frames or transitions (`.parquet`, docs/design.md §5.1e).
    Parquet,
}

impl FileFormat {
    /// The format a file name implies, by its extension.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "ndjson" | "jsonl" => Some(Self::Ndjson),
            "csv" => Some(Self::Csv),
            "json" => Some(Self::Json),
            "mcap" => Some(Self::Mcap),
            "parquet" | "pq" => Some(Self::Parquet),
            _ => None,
        }
    }

    /// The `Content-Type` the upload route reads this format under.
    pub fn content_type(self) -> &'static str {
        match self {
            Self::Ndjson => "application/x-ndjson",
            Self::Csv => "text/csv",
            Self::Json => "application/json",
            Self::Mcap => crate::ingest::MCAP_CONTENT_TYPE,
            Self::Parquet => crate::ingest::PARQUET_CONTENT_TYPE,
        }
    }
}

/// `causalnav upload FILE --dataset ID`.
#[derive(Debug, Clone, Args)]
pub struct UploadArgs {
    /// The file of transitions: NDJSON (`.ndjson`, `.jsonl`), CSV (`.csv`), a JSON array
    /// (`.json`), or a ROS 2 bag (`.mcap`, read with the default mapping; `import mcap` sets it).
    pub file: PathBuf,
    /// The dataset to append to (its id, as `POST /v1/datasets` returned it).
    #[arg(long)]
    pub dataset: String,
    /// The REST endpoint.
    #[arg(
        long,
        env = "CAUSALNAV_REST_URL",
        default_value = "http://127.0.0.1:8080"
    )]
    pub rest_url: String,
    /// The bearer token (admin scope).
    #[arg(long, env = "CAUSALNAV_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// PEM CA that the server's certificate must chain to (default for `https://`: the
    /// webpki roots).
    #[arg(long, env = "CAUSALNAV_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The format, when the file's extension does not say it.
    #[arg(long, value_enum)]
    pub format: Option<FileFormat>,
    /// The `Idempotency-Key` to send. Default: `sha256-` and the hex SHA-256 of the file, so
    /// that running the same upload twice stores it once.
    #[arg(long, conflicts_with = "no_idempotency_key")]
    pub idempotency_key: Option<String>,
    /// Send no `Idempotency-Key`: every run stores the file's rows again.
    #[arg(long)]
    pub no_idempotency_key: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Why an upload did not go through.
#[derive(Debug, Error)]
pub enum UploadError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Neither `--format` nor the extension names a format.
    #[error(
        "cannot tell the format of {path} from its extension; name it with --format \
         (ndjson, csv or json)"
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The CA file or the client settings are unusable.
    #[error("tls: {reason}")]
    Tls {
        /// What failed.
        reason: String,
    },
    /// The request did not reach the server, or its reply did not arrive.
    #[error("cannot reach {url}: {reason}")]
    Transport {
        /// The upload URL.
        url: String,
        /// The transport's error, with its causes.
        reason: String,
    },
    /// The server refused the upload. Uploads are all or nothing, so none of the file's rows
    /// were stored.
    #[error("{}", refusal_text(*.status, code, message))]
    Refused {
        /// The HTTP status.
        status: u16,
        /// The error body's `code`, e.g. `invalid_row`.
        code: String,
        /// The error body's `message`, which names the row and column of a bad value.
        message: String,
    },
    /// A success status with a body that is not an upload report.
    #[error("the server's reply is not an upload report: {0}")]
    Reply(String),
}

fn refusal_text(status: u16, code: &str, message: &str) -> String {
    let hint = match status {
        401 => "; pass an admin token with --token or CAUSALNAV_TOKEN",
        403 => "; uploads need a token with the admin scope",
        409 => "; this key was used for another body: give a new --idempotency-key",
        _ if (400..500).contains(&status) => "; nothing from this file was stored",
        _ => "",
    };
    format!("the server refused the upload (HTTP {status}, {code}): {message}{hint}")
}

/// What a finished upload reports: the server's report, and the key it was sent under.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadOutcome {
    /// The server's report.
    pub report: IngestReport,
    /// The `Idempotency-Key` sent, if any.
    pub idempotency_key: Option<String>,
}

/// The default idempotency key of a file: `sha256-` and the hex digest of its bytes, read in
/// pieces so that a large file is not held in memory.
pub async fn content_key(path: &Path) -> Result<String, UploadError> {
    let read_err = |source| UploadError::Read {
        path: path.to_owned(),
        source,
    };
    let mut file = tokio::fs::File::open(path).await.map_err(read_err)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).await.map_err(read_err)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(format!("sha256-{}", crate::ingest::hex_digest(hasher)))
}

/// Records seen so far in the bytes sent: newline-terminated lines, less a CSV header. A JSON
/// array's records are not counted on the way (its layout need not be one per line).
struct RecordCount {
    format: FileFormat,
    lines: u64,
}

impl RecordCount {
    fn add(&mut self, chunk: &[u8]) {
        self.lines += chunk.iter().filter(|&&b| b == b'\n').count() as u64;
    }

    fn records(&self) -> Option<u64> {
        match self.format {
            FileFormat::Ndjson => Some(self.lines),
            FileFormat::Csv => Some(self.lines.saturating_sub(1)),
            FileFormat::Json | FileFormat::Mcap | FileFormat::Parquet => None,
        }
    }
}

fn client(args: &UploadArgs) -> Result<reqwest::Client, UploadError> {
    crate::tls::process_provider();
    let mut builder = reqwest::Client::builder()
        .use_rustls_tls()
        .connect_timeout(Duration::from_secs(10));
    if let Some(ca) = &args.tls_ca {
        let pem = std::fs::read(ca).map_err(|e| UploadError::Tls {
            reason: format!("reading {}: {e}", ca.display()),
        })?;
        let cert = reqwest::Certificate::from_pem(&pem).map_err(|e| UploadError::Tls {
            reason: format!("{}: {e}", ca.display()),
        })?;
        builder = builder.add_root_certificate(cert);
    }
    builder.build().map_err(|e| UploadError::Tls {
        reason: e.to_string(),
    })
}

/// A transport error's chain of causes, which is where reqwest keeps the useful part
/// ("connection refused", "invalid peer certificate"); its own text repeats the URL.
fn with_causes(e: &reqwest::Error) -> String {
    let mut parts = Vec::new();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        parts.push(s.to_string());
        source = s.source();
    }
    if parts.is_empty() {
        e.to_string()
    } else {
        parts.join(": ")
    }
}

/// `causalnav import mcap FILE --dataset ID`: a ROS 2 bag with its mapping (§5.1d).
#[derive(Debug, Clone, Args)]
pub struct ImportMcapArgs {
    /// The file, the dataset and the connection, as for `upload`.
    #[command(flatten)]
    pub upload: UploadArgs,
    /// Topic of the pose (nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped).
    #[arg(long, default_value = "/odom")]
    pub pose_topic: String,
    /// Topic of the command (geometry_msgs/msg/Twist or TwistStamped).
    #[arg(long, default_value = "/cmd_vel")]
    pub command_topic: String,
    /// Control period to resample at, in seconds.
    #[arg(long, default_value_t = 0.1)]
    pub period: f64,
    /// A pose gap longer than this starts a new episode, and an older command is stale
    /// (seconds; default 5 periods).
    #[arg(long)]
    pub gap: Option<f64>,
    /// Largest distance from a command to its nearest action, in action-parameter units.
    #[arg(long, default_value_t = 0.05)]
    pub tolerance: f64,
    /// How far out of log-time order messages may arrive (seconds).
    #[arg(long, default_value_t = 1.0)]
    pub reorder: f64,
    /// Pose field per state dimension, comma-separated (e.g. `x,y,yaw`; default: the
    /// dimensions' names).
    #[arg(long)]
    pub state: Option<String>,
    /// Twist field per action parameter, comma-separated (e.g. `linear.x,angular.z`;
    /// default: the parameters' names).
    #[arg(long)]
    pub command: Option<String>,
    /// The feature of every row, comma-separated (required when the schema has features).
    #[arg(long)]
    pub feature: Option<String>,
    /// Episode name prefix (default: the file's stem).
    #[arg(long)]
    pub episode: Option<String>,
    /// Topic of episode ends (std_msgs/msg/String: `failure` or `goal`); default none.
    #[arg(long)]
    pub terminal_topic: Option<String>,
}

impl ImportMcapArgs {
    /// The upload route's query for this mapping (docs/design.md §5.1d).
    pub fn query(&self) -> Result<String, UploadError> {
        let q = crate::ingest::McapQuery {
            pose_topic: Some(self.pose_topic.clone()),
            command_topic: Some(self.command_topic.clone()),
            period: Some(self.period),
            gap: self.gap,
            tolerance: Some(self.tolerance),
            reorder: Some(self.reorder),
            state: self.state.clone(),
            command: self.command.clone(),
            feature: self.feature.clone(),
            episode: Some(
                self.episode
                    .clone()
                    .unwrap_or_else(|| default_episode(&self.upload.file)),
            ),
            terminal_topic: self.terminal_topic.clone(),
        };
        serde_urlencoded::to_string(&q).map_err(|e| UploadError::Reply(e.to_string()))
    }
}

/// An MCAP file's episodes are named after it unless told otherwise.
fn default_episode(path: &Path) -> String {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .unwrap_or("mcap")
        .to_owned()
}

/// `causalnav import parquet FILE --dataset ID`: frames or transitions in columns (§5.1e).
#[derive(Debug, Clone, Args)]
pub struct ImportParquetArgs {
    /// The file, the dataset and the connection, as for `upload`.
    #[command(flatten)]
    pub upload: UploadArgs,
    /// State columns, comma-separated; a list column gives all its entries (default
    /// `observation.state`, else the state names).
    #[arg(long)]
    pub state: Option<String>,
    /// Next-state columns: rows are transitions. Without them rows are frames, each paired
    /// with the next frame of its episode.
    #[arg(long)]
    pub next_state: Option<String>,
    /// Feature columns (default: the feature names).
    #[arg(long)]
    pub feature: Option<String>,
    /// Column of the action as an index or a name.
    #[arg(long, conflicts_with = "action_params")]
    pub action: Option<String>,
    /// Action-parameter columns, matched to the nearest action.
    #[arg(long)]
    pub action_params: Option<String>,
    /// Largest distance from logged action parameters to their action.
    #[arg(long)]
    pub tolerance: Option<f64>,
    /// Episode column (default `episode_index`, else `episode`).
    #[arg(long)]
    pub episode: Option<String>,
    /// Step column (default `frame_index`, else `t`).
    #[arg(long)]
    pub step: Option<String>,
    /// Propensity column (default `propensity` if present).
    #[arg(long)]
    pub propensity: Option<String>,
    /// Reward column (default `reward` if present).
    #[arg(long)]
    pub reward: Option<String>,
    /// Terminal column, text `failure` / `goal` / null (default `terminal` if present).
    #[arg(long)]
    pub terminal: Option<String>,
}

/// Run `causalnav import parquet`: the upload, with the column mapping as the route's query.
pub async fn run_import_parquet(args: &ImportParquetArgs) -> Result<UploadOutcome, UploadError> {
    let q = crate::ingest::ParquetQuery {
        state: args.state.clone(),
        next_state: args.next_state.clone(),
        feature: args.feature.clone(),
        action: args.action.clone(),
        action_params: args.action_params.clone(),
        tolerance: args.tolerance,
        episode: args.episode.clone(),
        step: args.step.clone(),
        propensity: args.propensity.clone(),
        reward: args.reward.clone(),
        terminal: args.terminal.clone(),
    };
    let query = serde_urlencoded::to_string(&q).map_err(|e| UploadError::Reply(e.to_string()))?;
    let mut upload = args.upload.clone();
    upload.format = Some(FileFormat::Parquet);
    run_upload_with_query(&upload, Some(query)).await
}

/// Run `causalnav import mcap`: the upload, with the mapping as the route's query.
pub async fn run_import_mcap(args: &ImportMcapArgs) -> Result<UploadOutcome, UploadError> {
    let mut upload = args.upload.clone();
    upload.format = Some(FileFormat::Mcap);
    run_upload_with_query(&upload, Some(args.query()?)).await
}

/// Run `causalnav upload`: stream the file, show progress, and return the server's report.
pub async fn run_upload(args: &UploadArgs) -> Result<UploadOutcome, UploadError> {
    let format = args.format.or_else(|| FileFormat::from_path(&args.file));
    // A bag uploaded without `import mcap` still names its episodes after the file.
    let query = (format == Some(FileFormat::Mcap)).then(|| {
        serde_urlencoded::to_string([("episode", default_episode(&args.file))]).unwrap_or_default()
    });
    run_upload_with_query(args, query).await
}

async fn run_upload_with_query(
    args: &UploadArgs,
    query: Option<String>,
) -> Result<UploadOutcome, UploadError> {
    let format = args
        .format
        .or_else(|| FileFormat::from_path(&args.file))
        .ok_or_else(|| UploadError::UnknownFormat {
            path: args.file.clone(),
        })?;
    let read_err = |source| UploadError::Read {
        path: args.file.clone(),
        source,
    };
    let key = match (&args.idempotency_key, args.no_idempotency_key) {
        (Some(k), _) => Some(k.clone()),
        (None, true) => None,
        (None, false) => Some(content_key(&args.file).await?),
    };
    let file = tokio::fs::File::open(&args.file).await.map_err(read_err)?;
    let size = file.metadata().await.map_err(read_err)?.len();
    let client = client(args)?;

    let bar = ProgressBar::with_draw_target(
        Some(size),
        if args.quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    // The template is a constant; were it ever refused, the plain bar still shows progress.
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {bytes}/{total_bytes} ({bytes_per_sec}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let progress = bar.clone();
    let mut count = RecordCount { format, lines: 0 };
    let body = ReaderStream::with_capacity(file, 1 << 16).map(move |chunk| {
        if let Ok(bytes) = &chunk {
            count.add(bytes);
            progress.inc(bytes.len() as u64);
            if let Some(n) = count.records() {
                progress.set_message(format!("{n} rows"));
            }
        }
        chunk
    });

    let base = args.rest_url.trim_end_matches('/');
    let url = match &query {
        Some(q) if !q.is_empty() => format!("{base}/v1/datasets/{}/transitions?{q}", args.dataset),
        _ => format!("{base}/v1/datasets/{}/transitions", args.dataset),
    };
    let mut req = client
        .post(&url)
        .header(reqwest::header::CONTENT_TYPE, format.content_type())
        .body(reqwest::Body::wrap_stream(body));
    if let Some(t) = &args.token {
        req = req.bearer_auth(t);
    }
    if let Some(k) = &key {
        req = req.header("idempotency-key", k);
    }
    let transport = |e: reqwest::Error| UploadError::Transport {
        url: url.clone(),
        reason: with_causes(&e),
    };
    let resp = req.send().await.map_err(|e| {
        bar.abandon();
        transport(e)
    })?;
    let status = resp.status();
    let text = resp.text().await.map_err(transport)?;
    bar.finish_and_clear();
    let body: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
    if !status.is_success() {
        let err = &body["error"];
        return Err(UploadError::Refused {
            status: status.as_u16(),
            code: err["code"].as_str().unwrap_or("unknown").to_owned(),
            message: err["message"]
                .as_str()
                .map_or_else(|| text.trim().to_owned(), str::to_owned),
        });
    }
    let report = serde_json::from_value(body).map_err(|_| UploadError::Reply(text))?;
    Ok(UploadOutcome {
        report,
        idempotency_key: key,
    })
}

/// The line printed to stderr after a successful upload.
pub fn summary(outcome: &UploadOutcome) -> String {
    let r = &outcome.report;
    let total = r.total;
    if r.idempotent_replay {
        format!(
            "this file was uploaded before (key {}): nothing stored again; the dataset holds \
             {total} transitions",
            outcome.idempotency_key.as_deref().unwrap_or("-")
        )
    } else if let Some(crate::ingest::ImportReport::Parquet(p)) = &r.import {
        format!(
            "stored {} transitions from {} rows ({} layout, {} episodes); left out {} rows \
             with action parameters beyond the tolerance and {} frames followed by a step gap; \
             the dataset holds {total}",
            r.inserted, p.rows, p.layout, p.episodes, p.beyond_tolerance, p.step_gaps
        )
    } else if let Some(crate::ingest::ImportReport::Mcap(m)) = &r.import {
        format!(
            "stored {} transitions from {} messages ({} pose, {} command; {} episodes); \
             left out {} ticks with a command beyond the tolerance and {} without a command; \
             the dataset holds {total}",
            r.inserted,
            m.messages,
            m.pose_messages,
            m.command_messages,
            m.episodes,
            m.beyond_tolerance,
            m.without_command
        )
    } else {
        format!(
            "stored {} transitions; the dataset holds {total}",
            r.inserted
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_follow_the_extension_case_insensitively() {
        // The container formats' content types are the ingest's own.
        assert_eq!(
            FileFormat::Mcap.content_type(),
            crate::ingest::MCAP_CONTENT_TYPE
        );
        assert_eq!(
            FileFormat::Parquet.content_type(),
            crate::ingest::PARQUET_CONTENT_TYPE
        );
        let f = |p: &str| FileFormat::from_path(Path::new(p));
        assert_eq!(f("logs/run1.ndjson"), Some(FileFormat::Ndjson));
        assert_eq!(f("run.JSONL"), Some(FileFormat::Ndjson));
        assert_eq!(f("run.csv"), Some(FileFormat::Csv));
        assert_eq!(f("run.json"), Some(FileFormat::Json));
        assert_eq!(f("bag/run.MCAP"), Some(FileFormat::Mcap));
        assert_eq!(f("run.parquet"), Some(FileFormat::Parquet));
        assert_eq!(f("run.txt"), None);
        assert_eq!(f("run"), None);
    }

    #[test]
    fn csv_rows_exclude_the_header_and_json_arrays_are_not_counted() {
        let mut csv = RecordCount {
            format: FileFormat::Csv,
            lines: 0,
        };
        csv.add(b"a,b\n1,2\n3,");
        csv.add(b"4\n");
        assert_eq!(csv.records(), Some(2));
        let mut json = RecordCount {
            format: FileFormat::Json,
            lines: 0,
        };
        json.add(b"[{}\n,{}]\n");
        assert_eq!(json.records(), None);
    }

    #[test]
    fn refusals_say_that_nothing_was_stored_and_what_to_do() {
        let t = refusal_text(
            400,
            "invalid_row",
            "row 7, column `action`: unknown action `fly`",
        );
        assert_eq!(
            t,
            "the server refused the upload (HTTP 400, invalid_row): row 7, column `action`: \
             unknown action `fly`; nothing from this file was stored"
        );
        assert!(refusal_text(401, "unauthenticated", "m").ends_with("CAUSALNAV_TOKEN"));
        assert!(refusal_text(409, "idempotency_conflict", "m").contains("--idempotency-key"));
        assert!(refusal_text(503, "unavailable", "m").ends_with(": m"));
    }
}
