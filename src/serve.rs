//! `causalnav serve`: configuration, logging, the two listeners over one service core, and graceful
//! shutdown on SIGINT and SIGTERM (docs/design.md §5).
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, ValueEnum};
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::sync::broadcast;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;
use tower_http::trace::TraceLayer;

use crate::api::auth::{AuthConfigError, Scope, TokenSet};
use crate::api::grpc::PlannerService;
use crate::api::metrics::GrpcMetricsLayer;
use crate::api::rest;
use crate::defaults;
use crate::jobs::{JobEvent, JobWork, PipelineWork, Runner, RunnerConfig, RunnerHandle};
use crate::proto::planner_server::PlannerServer;
use crate::service::{Limits, Metrics, MetricsError, Service};
use crate::store::{self, StoreError};
use crate::tls::{self, ServerTls, TlsError, TlsFiles};

/// The log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line, for log shippers.
    Json,
}

/// Every `serve` setting; each flag has a matching environment variable.
#[derive(Debug, Clone, Args)]
pub struct ServeConfig {
    /// Store URL: `sqlite:path` (created if missing) or `postgres://…` for several replicas.
    #[arg(long, env = "DATABASE_URL", default_value = defaults::DATABASE_URL)]
    pub database_url: String,
    /// REST listen address.
    #[arg(long, env = "CAUSALNAV_REST_ADDR", default_value = defaults::REST_ADDR)]
    pub rest_addr: SocketAddr,
    /// gRPC listen address.
    #[arg(long, env = "CAUSALNAV_GRPC_ADDR", default_value = defaults::GRPC_ADDR)]
    pub grpc_addr: SocketAddr,
    /// Admin-scope bearer tokens (comma-separated in the env var).
    #[arg(
        long = "admin-token",
        env = "CAUSALNAV_ADMIN_TOKENS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub admin_tokens: Vec<String>,
    /// Robot-scope bearer tokens (comma-separated in the env var).
    #[arg(
        long = "robot-token",
        env = "CAUSALNAV_ROBOT_TOKENS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub robot_tokens: Vec<String>,
    /// PEM certificate chain for TLS on both listeners (with `--tls-key`).
    #[arg(long, env = "CAUSALNAV_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of `--tls-cert`.
    #[arg(long, env = "CAUSALNAV_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificates: gRPC then requires a client certificate issued by one of them
    /// (mutual TLS for robots). Needs `--tls-cert`.
    #[arg(long, env = "CAUSALNAV_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// Accept every request without a token. For local use only.
    #[arg(long, env = "CAUSALNAV_INSECURE_NO_AUTH")]
    pub insecure_no_auth: bool,
    /// Log format.
    #[arg(long, env = "CAUSALNAV_LOG_FORMAT", value_enum, default_value = "text")]
    pub log_format: LogFormat,
    /// Log filter (tracing `EnvFilter` syntax).
    #[arg(long, env = "CAUSALNAV_LOG", default_value = defaults::LOG)]
    pub log: String,
    /// Largest accepted upload body in bytes; larger uploads get 413.
    #[arg(long, env = "CAUSALNAV_MAX_UPLOAD_BYTES", default_value_t = defaults::MAX_UPLOAD_BYTES)]
    pub max_upload_bytes: u64,
    /// Most points in one synchronous `/moments` request.
    #[arg(long, env = "CAUSALNAV_MAX_MOMENT_POINTS", default_value_t = defaults::MAX_MOMENT_POINTS)]
    pub max_moment_points: usize,
    /// Most supporting states a submitted job may ask for (`support.n`, or the product of
    /// `support.shape`), in 1..=2^20; larger specs get 400 at submission.
    #[arg(
        long,
        env = "CAUSALNAV_MAX_SUPPORT_STATES",
        default_value_t = defaults::MAX_SUPPORT_STATES,
        value_parser = parse_support_cap
    )]
    pub max_support_states: usize,
    /// Most states in one `GetActions` call.
    #[arg(long, env = "CAUSALNAV_MAX_BATCH", default_value_t = defaults::MAX_BATCH)]
    pub max_batch: usize,
    /// Job workers in this process (0 = serve queries only, run no jobs).
    #[arg(long, env = "CAUSALNAV_WORKERS", default_value_t = defaults::WORKERS)]
    pub workers: usize,
    /// Job lease in seconds; a job whose worker died is reclaimed after it expires.
    #[arg(long, env = "CAUSALNAV_LEASE_SECONDS", default_value_t = defaults::LEASE_SECONDS)]
    pub lease_seconds: f64,
    /// How often the policy cache follows the store (new versions from any replica), in ms.
    #[arg(long, env = "CAUSALNAV_POLICY_REFRESH_MS", default_value_t = defaults::POLICY_REFRESH_MS)]
    pub policy_refresh_ms: u64,
    /// Policies that must be loaded before `/readyz` reports ready.
    #[arg(
        long = "require-policy",
        env = "CAUSALNAV_REQUIRE_POLICIES",
        value_delimiter = ','
    )]
    pub require_policies: Vec<String>,
    /// Seconds to wait for in-flight requests at shutdown before closing connections.
    #[arg(long, env = "CAUSALNAV_SHUTDOWN_GRACE_SECONDS", default_value_t = defaults::SHUTDOWN_GRACE_SECONDS)]
    pub shutdown_grace_seconds: f64,
}

/// `--max-support-states`: a count in 1..=2^20, the most the planner can build.
fn parse_support_cap(text: &str) -> Result<usize, String> {
    let max = causalnav_core::plan::MAX_SUPPORT;
    match text.parse::<usize>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!("expected a count in 1..={max}, got `{text}`")),
    }
}

impl ServeConfig {
    /// The defaults of every flag, with both listeners on ephemeral loopback ports (for tests).
    pub fn ephemeral(database_url: impl Into<String>) -> Self {
        Self {
            database_url: database_url.into(),
            rest_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            grpc_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            admin_tokens: Vec::new(),
            robot_tokens: Vec::new(),
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            insecure_no_auth: false,
            log_format: LogFormat::Text,
            log: defaults::LOG.into(),
            max_upload_bytes: defaults::MAX_UPLOAD_BYTES,
            max_moment_points: defaults::MAX_MOMENT_POINTS,
            max_batch: defaults::MAX_BATCH,
            max_support_states: defaults::MAX_SUPPORT_STATES,
            workers: defaults::WORKERS,
            lease_seconds: defaults::LEASE_SECONDS,
            policy_refresh_ms: defaults::POLICY_REFRESH_MS,
            require_policies: Vec::new(),
            shutdown_grace_seconds: defaults::SHUTDOWN_GRACE_SECONDS,
        }
    }
}

/// Why the server could not start or stopped with an error.
#[derive(Debug, Error)]
pub enum ServeError {
    /// The token configuration is unusable.
    #[error(transparent)]
    Auth(#[from] AuthConfigError),
    /// The store could not be opened or migrated.
    #[error("store: {0}")]
    Store(#[from] StoreError),
    /// A listener could not bind or failed.
    #[error("{what}: {source}")]
    Io {
        /// Which listener.
        what: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The gRPC server failed.
    #[error("grpc server: {0}")]
    Grpc(#[from] tonic::transport::Error),
    /// The metrics could not be set up.
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// The reflection service could not read the descriptor set.
    #[error("grpc reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// A setting is out of range.
    #[error("invalid `--{flag}`: {reason}")]
    BadConfig {
        /// The flag.
        flag: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The TLS files are unusable.
    #[error("tls: {0}")]
    Tls(#[from] TlsError),
    /// A server task panicked.
    #[error("server task failed: {0}")]
    Join(#[from] tokio::task::JoinError),
}

/// Install the global tracing subscriber (call once per process, from `main`).
pub fn init_logging(format: LogFormat, filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colour codes only on a terminal: in files, journald and log collectors they are noise.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stdout());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi);
    // `try_init` fails only when a subscriber is already installed, which is then kept.
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

/// A started server: its bound addresses, its service and the handle to stop it.
pub struct RunningServer {
    /// Where REST listens.
    pub rest_addr: SocketAddr,
    /// Where gRPC listens.
    pub grpc_addr: SocketAddr,
    service: Service,
    shutdown: CancellationToken,
    rest: JoinHandle<Result<(), ServeError>>,
    grpc: JoinHandle<Result<(), ServeError>>,
    follower: JoinHandle<()>,
    readiness: JoinHandle<()>,
    /// `https` when both listeners speak TLS, else `http`.
    scheme: &'static str,
    runner: Option<RunnerHandle>,
    events: Option<JoinHandle<()>>,
    grace: Duration,
}

/// The overall status (`""`) and the Planner's, which always agree: the process serves nothing
/// else.
async fn set_health(health: &HealthReporter, status: ServingStatus) {
    health.set_service_status("", status).await;
    health
        .set_service_status(crate::proto::planner_server::SERVICE_NAME, status)
        .await;
}

/// `/readyz` as a gRPC health status.
async fn readiness_status(service: &Service) -> ServingStatus {
    match service.ready().await {
        Ok(()) => ServingStatus::Serving,
        Err(_) => ServingStatus::NotServing,
    }
}

/// Keep gRPC health equal to `/readyz` (docs/design.md §5.2): from the status published at
/// start, check `Service::ready` at the policy cache's refresh cadence and publish changes,
/// until shutdown.
async fn follow_readiness(
    service: Service,
    health: HealthReporter,
    every: Duration,
    published: ServingStatus,
) {
    // The start-up check was just made; the first tick comes one interval later.
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + every, every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last = Some(published);
    loop {
        tokio::select! {
            _ = service.shutdown_token().cancelled() => break,
            _ = tick.tick() => {}
        }
        let status = readiness_status(&service).await;
        if last != Some(status) {
            set_health(&health, status).await;
            last = Some(status);
        }
    }
    set_health(&health, ServingStatus::NotServing).await;
}

/// Follow the local runner: job durations into the histogram, and a published version into the
/// cache at once instead of at the next poll.
async fn observe_jobs(service: Service, mut events: broadcast::Receiver<JobEvent>) {
    loop {
        match events.recv().await {
            Ok(JobEvent::Finished {
                kind,
                status,
                seconds,
                ..
            }) => service
                .metrics()
                .job_duration
                .with_label_values(&[kind.as_str(), status.as_str()])
                .observe(seconds),
            Ok(JobEvent::Published { name, version }) => {
                tracing::info!(policy = %name, version = version.get(), "job published a policy version");
                if let Err(e) = service.refresh().await {
                    tracing::warn!(error = %e, "policy cache refresh after publish failed");
                }
            }
            Ok(JobEvent::Started { .. }) => {}
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(missed = n, "job event observer lagged");
            }
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

fn seconds(flag: &'static str, v: f64) -> Result<Duration, ServeError> {
    if v.is_finite() && v > 0.0 && v <= 86_400.0 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(ServeError::BadConfig {
            flag,
            reason: format!("{v} is not in (0, 86400] seconds"),
        })
    }
}

/// Open the store, bind both listeners and start serving with the production job work; returns
/// once both listeners accept connections.
pub async fn start(config: ServeConfig) -> Result<RunningServer, ServeError> {
    start_with_work(config, production_work()).await
}

/// The job work `serve` runs: estimation and planning through the pipeline (docs/design.md §5.4).
fn production_work() -> Option<Arc<dyn JobWork>> {
    Some(PipelineWork::shared())
}

/// [`start`] with an explicit job work; `None` runs no job workers in this process.
pub async fn start_with_work(
    config: ServeConfig,
    work: Option<Arc<dyn JobWork>>,
) -> Result<RunningServer, ServeError> {
    let tokens = if config.insecure_no_auth {
        tracing::warn!(
            "!!! --insecure-no-auth: AUTHENTICATION IS OFF. Every request is treated as admin. \
             Never expose this server beyond localhost. !!!"
        );
        TokenSet::insecure()
    } else {
        TokenSet::new(&config.admin_tokens, &config.robot_tokens)?
    };
    let tls = match (&config.tls_cert, &config.tls_key) {
        (Some(cert), Some(key)) => Some(ServerTls::load(&TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
            client_ca: config.tls_client_ca.clone(),
        })?),
        (None, None) if config.tls_client_ca.is_none() => None,
        _ => {
            return Err(ServeError::BadConfig {
                flag: "tls-cert",
                reason:
                    "`--tls-cert` and `--tls-key` go together, and `--tls-client-ca` needs both"
                        .into(),
            })
        }
    };
    if tls.is_none() && !config.insecure_no_auth {
        for (name, addr) in [("REST", config.rest_addr), ("gRPC", config.grpc_addr)] {
            if !addr.ip().is_loopback() {
                tracing::warn!(
                    listener = name, %addr,
                    "!!! bearer tokens will cross the network in plaintext: anyone on the path \
                     can read and replay them. Give --tls-cert and --tls-key. !!!"
                );
            }
        }
    }
    let grace = seconds("shutdown-grace-seconds", config.shutdown_grace_seconds)?;
    let lease = seconds("lease-seconds", config.lease_seconds)?;
    if config.policy_refresh_ms == 0 {
        return Err(ServeError::BadConfig {
            flag: "policy-refresh-ms",
            reason: "must be at least 1".into(),
        });
    }
    let store = store::connect(&config.database_url).await?;
    tracing::info!(
        store = %store::redact_password(&config.database_url),
        engine = ?store.engine(),
        "store open, migrations applied"
    );
    let metrics = Metrics::new()?;
    let shutdown = CancellationToken::new();
    let limits = Limits {
        max_upload_bytes: config.max_upload_bytes,
        max_moment_points: config.max_moment_points,
        max_batch: config.max_batch,
        max_support_states: config.max_support_states,
    };
    let runner = match (config.workers, work) {
        (0, _) => None,
        (_, None) => {
            tracing::warn!("this build has no job work; serving queries only, running no jobs");
            None
        }
        (workers, Some(work)) => {
            let mut rc = RunnerConfig::with_lease(lease);
            rc.workers = workers;
            rc.shutdown_grace = grace;
            Some(Runner::start(store.clone(), work, rc))
        }
    };
    let service = Service::new(
        store,
        metrics.clone(),
        limits,
        config.require_policies.clone(),
        shutdown.clone(),
        runner.as_ref().map(RunnerHandle::waker),
    );
    let events = runner
        .as_ref()
        .map(|r| tokio::spawn(observe_jobs(service.clone(), r.events())));
    // Load required policies before accepting traffic, so a ready replica answers at once.
    if let Err(e) = service.refresh().await {
        tracing::warn!(error = %e, "initial policy load failed; retrying in the background");
    }

    let rest_listener = TcpListener::bind(config.rest_addr)
        .await
        .map_err(|source| ServeError::Io {
            what: "bind REST listener",
            source,
        })?;
    let rest_addr = rest_listener
        .local_addr()
        .map_err(|source| ServeError::Io {
            what: "REST listener address",
            source,
        })?;
    let grpc_listener = TcpListener::bind(config.grpc_addr)
        .await
        .map_err(|source| ServeError::Io {
            what: "bind gRPC listener",
            source,
        })?;
    let grpc_addr = grpc_listener
        .local_addr()
        .map_err(|source| ServeError::Io {
            what: "gRPC listener address",
            source,
        })?;

    let app = rest::router(service.clone(), tokens.clone()).layer(TraceLayer::new_for_http());
    let rest_stop = shutdown.clone();
    let (rest_tls, grpc_tls) = match tls {
        Some(t) => (Some(t.rest), Some(t.grpc)),
        None => (None, None),
    };
    let scheme = if rest_tls.is_some() { "https" } else { "http" };
    let rest = tokio::spawn(async move {
        let served = match rest_tls {
            Some(acceptor) => tls::serve_rest(rest_listener, acceptor, app, rest_stop).await,
            None => {
                axum::serve(rest_listener, app)
                    .with_graceful_shutdown(rest_stop.cancelled_owned())
                    .await
            }
        };
        served.map_err(|source| ServeError::Io {
            what: "REST server",
            source,
        })
    });

    let (health, health_service) = tonic_health::server::health_reporter();
    // The first check before the listener serves, so health never says more than `/readyz`.
    let initial = readiness_status(&service).await;
    set_health(&health, initial).await;
    let readiness = tokio::spawn(follow_readiness(
        service.clone(),
        health.clone(),
        Duration::from_millis(config.policy_refresh_ms),
        initial,
    ));
    // Both reflection protocols: grpcurl and grpcui speak `v1`, many older clients `v1alpha`.
    let reflection_sets = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(crate::proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection_sets()
        .register_encoded_file_descriptor_set(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_alpha = reflection_sets()
        .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let planner = PlannerServer::with_interceptor(
        PlannerService::new(service.clone()),
        tokens.interceptor(Scope::Robot),
    );
    let incoming =
        tonic::transport::server::TcpIncoming::from(grpc_listener).with_nodelay(Some(true));
    let grpc_stop = shutdown.clone();
    let grpc = tokio::spawn(async move {
        let mut builder = tonic::transport::Server::builder();
        if let Some(config) = grpc_tls {
            builder = builder.tls_config(config)?;
        }
        let result = builder
            .layer(GrpcMetricsLayer::new(metrics))
            .add_service(health_service)
            .add_service(reflection)
            .add_service(reflection_alpha)
            .add_service(planner)
            .serve_with_incoming_shutdown(incoming, async move {
                grpc_stop.cancelled().await;
                set_health(&health, ServingStatus::NotServing).await;
            })
            .await;
        result.map_err(ServeError::from)
    });

    let follower = tokio::spawn(
        service
            .clone()
            .follow_store(Duration::from_millis(config.policy_refresh_ms)),
    );
    tracing::info!(%rest_addr, %grpc_addr, "causalnav serving");
    Ok(RunningServer {
        rest_addr,
        grpc_addr,
        service,
        shutdown,
        rest,
        grpc,
        follower,
        readiness,
        scheme,
        runner,
        events,
        grace,
    })
}

impl RunningServer {
    /// The service core both front ends share.
    pub fn service(&self) -> &Service {
        &self.service
    }

    /// `http://addr` of the REST listener.
    pub fn rest_url(&self) -> String {
        format!("{}://{}", self.scheme, self.rest_addr)
    }

    /// `http://addr` of the gRPC listener.
    pub fn grpc_url(&self) -> String {
        format!("{}://{}", self.scheme, self.grpc_addr)
    }

    /// Graceful shutdown: stop accepting, let in-flight requests finish (up to the grace period;
    /// streams end at their next message), then stop the jobs, handing running ones back.
    pub async fn shutdown(self) -> Result<(), ServeError> {
        tracing::info!("shutting down: finishing in-flight requests");
        self.shutdown.cancel();
        let drain = async {
            let rest = self.rest.await;
            let grpc = self.grpc.await;
            (rest, grpc)
        };
        let outcome = tokio::time::timeout(self.grace, drain).await;
        self.follower.abort();
        self.readiness.abort();
        // Requests are done; now the jobs: running ones go back to the queue for the next worker.
        if let Some(runner) = self.runner {
            runner.shutdown().await;
        }
        if let Some(events) = self.events {
            events.abort();
        }
        match outcome {
            Ok((rest, grpc)) => {
                rest??;
                grpc??;
            }
            Err(_) => {
                tracing::warn!(
                    grace_s = self.grace.as_secs_f64(),
                    "in-flight requests did not finish within the grace period; closing"
                );
            }
        }
        tracing::info!("shutdown complete");
        Ok(())
    }
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM (what container runtimes send).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for SIGINT");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("SIGINT received"),
        _ = term => tracing::info!("SIGTERM received"),
    }
}

/// `causalnav serve`: start, run until a signal, shut down gracefully.
pub async fn run(config: ServeConfig) -> Result<(), ServeError> {
    let server = start(config).await?;
    shutdown_signal().await;
    server.shutdown().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_support_cap_flag_takes_counts_the_planner_can_build() {
        assert_eq!(parse_support_cap("65536"), Ok(65_536));
        assert_eq!(parse_support_cap("1048576"), Ok(1 << 20));
        for bad in ["0", "1048577", "-3", "many"] {
            let e = parse_support_cap(bad).unwrap_err();
            assert!(e.contains("1..=1048576") && e.contains(bad), "{e}");
        }
    }
}
