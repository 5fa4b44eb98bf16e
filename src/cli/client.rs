//! `causalnav query` (one action query) and `causalnav loadtest` (an HDR-histogram load generator)
//! over gRPC — there is no grpcurl on the target machines.
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use hdrhistogram::Histogram;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::service::Interceptor;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

use std::collections::HashMap;

use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

use super::cpu::{CpuShares, CpuTicks};
use crate::proto::planner_client::PlannerClient;
use crate::proto::planner_server::SERVICE_NAME as PLANNER_SERVICE;
use crate::proto::{ActionBatch, ActionRequest, PolicyRequest};

/// A client-side failure.
#[derive(Debug, Error)]
pub enum ClientError {
    /// The server address is not a valid URI.
    #[error("invalid server address `{addr}`: {reason}")]
    BadAddress {
        /// The address given.
        addr: String,
        /// Why it is invalid.
        reason: String,
    },
    /// The token contains characters that cannot go in a header.
    #[error("the token is not a valid header value")]
    BadToken,
    /// An argument is out of range.
    #[error("invalid `{arg}`: {reason}")]
    BadArgument {
        /// The argument.
        arg: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Connecting failed.
    #[error("cannot connect to {addr}: {source}")]
    Connect {
        /// The address.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The server answered with an error status.
    #[error("server replied {code:?}: {message}")]
    Rpc {
        /// The gRPC code.
        code: tonic::Code,
        /// The server's message.
        message: String,
    },
    /// A TLS file could not be read or the TLS settings are unusable.
    #[error("tls: {reason}")]
    Tls {
        /// What failed.
        reason: String,
    },
    /// Every load-test call failed, so there is nothing to report.
    #[error("no call succeeded; first error: {first}")]
    NothingSucceeded {
        /// The first error seen.
        first: String,
    },
    /// Printing the result failed.
    #[error("cannot encode the result: {0}")]
    Encode(#[from] serde_json::Error),
}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        ClientError::Rpc {
            code: s.code(),
            message: s.message().to_owned(),
        }
    }
}

/// Where the server is and how to authenticate.
#[derive(Debug, Clone, Args)]
pub struct Connection {
    /// The gRPC endpoint.
    #[arg(
        long,
        env = "CAUSALNAV_GRPC_URL",
        default_value = "http://127.0.0.1:50051"
    )]
    pub grpc_url: String,
    /// The bearer token (robot or admin scope).
    #[arg(long, env = "CAUSALNAV_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// PEM CA that the server's certificate must chain to (default for `https://`: the
    /// webpki roots).
    #[arg(long, env = "CAUSALNAV_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// PEM client certificate, for a server that requires mutual TLS (with `--tls-key`).
    #[arg(long, env = "CAUSALNAV_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of `--tls-cert`.
    #[arg(long, env = "CAUSALNAV_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

/// Adds `authorization: Bearer <token>` to every call.
#[derive(Clone)]
pub struct BearerInterceptor(Option<MetadataValue<Ascii>>);

impl Interceptor for BearerInterceptor {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(h) = &self.0 {
            req.metadata_mut().insert("authorization", h.clone());
        }
        Ok(req)
    }
}

/// One HTTP/2 connection that sends the token on every call; any client can be built on it.
pub type AuthedChannel = InterceptedService<Channel, BearerInterceptor>;

/// The authenticated client type both commands use.
pub type AuthedClient = PlannerClient<AuthedChannel>;

impl Connection {
    /// TLS for an `https://` address or when a CA is given; `None` for plaintext.
    fn client_tls(&self) -> Result<Option<ClientTlsConfig>, ClientError> {
        if !self.grpc_url.starts_with("https://") && self.tls_ca.is_none() {
            return Ok(None);
        }
        let read = |p: &PathBuf| {
            std::fs::read(p).map_err(|e| ClientError::Tls {
                reason: format!("reading {}: {e}", p.display()),
            })
        };
        // tonic's client configuration reads the process default.
        crate::tls::process_provider();
        let mut tls = match &self.tls_ca {
            Some(ca) => ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca)?)),
            None => ClientTlsConfig::new().with_webpki_roots(),
        };
        if let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) {
            tls = tls.identity(Identity::from_pem(read(cert)?, read(key)?));
        }
        Ok(Some(tls))
    }

    /// Open one HTTP/2 connection and wrap it in a client that sends the token on every call.
    pub async fn connect(&self) -> Result<AuthedClient, ClientError> {
        Ok(PlannerClient::new(self.connect_channel().await?))
    }

    /// Open one HTTP/2 connection that sends the token on every call.
    pub async fn connect_channel(&self) -> Result<AuthedChannel, ClientError> {
        let endpoint = Endpoint::from_shared(self.grpc_url.clone())
            .map_err(|e| ClientError::BadAddress {
                addr: self.grpc_url.clone(),
                reason: e.to_string(),
            })?
            .tcp_nodelay(true);
        let endpoint = match self.client_tls()? {
            Some(tls) => endpoint.tls_config(tls).map_err(|e| ClientError::Tls {
                reason: e.to_string(),
            })?,
            None => endpoint,
        };
        let channel = endpoint
            .connect()
            .await
            .map_err(|source| ClientError::Connect {
                addr: self.grpc_url.clone(),
                source,
            })?;
        let header = match &self.token {
            Some(t) => Some(
                format!("Bearer {t}")
                    .parse()
                    .map_err(|_| ClientError::BadToken)?,
            ),
            None => None,
        };
        Ok(InterceptedService::new(channel, BearerInterceptor(header)))
    }
}

/// `causalnav query`: ask for one action and print the reply as JSON.
#[derive(Debug, Clone, Args)]
pub struct QueryArgs {
    /// Server and token.
    #[command(flatten)]
    pub conn: Connection,
    /// The policy, `name` or `name@version`.
    #[arg(long)]
    pub policy: String,
    /// The state, comma-separated (e.g. `1.0,2.0,0.3`).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub state: Vec<f64>,
    /// The feature, comma-separated (empty when the schema has none).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub feature: Vec<f64>,
    /// Print the policy's info instead of querying an action.
    #[arg(long)]
    pub info: bool,
}

/// The JSON `causalnav query` prints.
#[derive(Debug, Serialize)]
struct QueryOutput {
    action: u32,
    action_name: String,
    action_params: Vec<f64>,
    value: f64,
    /// `null` where the reply marks the action as having no score.
    q_values: Vec<Option<f64>>,
    out_of_support: bool,
    policy_version: u64,
}

/// Run `causalnav query` and return the JSON text to print.
pub async fn run_query(args: &QueryArgs) -> Result<String, ClientError> {
    let mut client = args.conn.connect().await?;
    if args.info {
        let info = client
            .get_policy(PolicyRequest {
                policy: args.policy.clone(),
            })
            .await?
            .into_inner();
        let settings: serde_json::Value =
            serde_json::from_str(&info.settings_json).unwrap_or(serde_json::Value::Null);
        return Ok(serde_json::to_string_pretty(&serde_json::json!({
            "name": info.name, "version": info.version, "dataset_id": info.dataset_id,
            "job_id": info.job_id, "supporting_states": info.supporting_states,
            "action_names": info.action_names, "state_names": info.state_names,
            "feature_names": info.feature_names, "created_at": info.created_at,
            "settings": settings,
        }))?);
    }
    let r = client
        .get_action(ActionRequest {
            policy: args.policy.clone(),
            state: args.state.clone(),
            feature: args.feature.clone(),
            request_id: String::new(),
        })
        .await?
        .into_inner();
    Ok(serde_json::to_string_pretty(&QueryOutput {
        action: r.action,
        action_name: r.action_name,
        action_params: r.action_params,
        value: r.value,
        q_values: r
            .q_values
            .iter()
            .zip(&r.q_defined)
            .map(|(q, &defined)| defined.then_some(*q))
            .collect(),
        out_of_support: r.out_of_support,
        policy_version: r.policy_version,
    })?)
}

/// Which RPC the load test drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoadRpc {
    /// Unary `GetAction`, one state per call.
    GetAction,
    /// Unary `GetActions`, `--batch` states per call.
    GetActions,
    /// `StreamActions`, one long-lived stream per caller, one request in flight per stream.
    Stream,
    /// `grpc.health.v1.Health/Check` of the Planner: the trivial RPC on the same server and
    /// connections, a same-run baseline for the others.
    HealthCheck,
}

/// `causalnav loadtest`: drive one RPC at a fixed concurrency for a fixed time.
#[derive(Debug, Clone, Args)]
pub struct LoadtestArgs {
    /// Server and token.
    #[command(flatten)]
    pub conn: Connection,
    /// The policy, `name` or `name@version`.
    #[arg(long)]
    pub policy: String,
    /// The RPC to drive.
    #[arg(long, value_enum, default_value = "get-action")]
    pub rpc: LoadRpc,
    /// Concurrent callers, each with one request in flight.
    #[arg(long, default_value_t = 64)]
    pub concurrency: usize,
    /// HTTP/2 connections the callers are spread over.
    #[arg(long, default_value_t = 4)]
    pub connections: usize,
    /// Seconds to run (after a one-second warm-up that is not measured).
    #[arg(long, default_value_t = 10.0)]
    pub duration_secs: f64,
    /// States per `GetActions` call.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Centre of the box states are drawn from, comma-separated.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub state: Vec<f64>,
    /// Half-width of the box per state dimension (one value repeats for all).
    #[arg(long, value_delimiter = ',', default_value = "1.0")]
    pub spread: Vec<f64>,
    /// The feature sent with every request.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub feature: Vec<f64>,
    /// Seed of the state sampler.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// The JSON `causalnav loadtest` prints.
#[derive(Debug, Serialize)]
pub struct LoadtestReport {
    /// The RPC driven.
    pub rpc: LoadRpc,
    /// Concurrent callers.
    pub concurrency: usize,
    /// HTTP/2 connections.
    pub connections: usize,
    /// Measured seconds.
    pub duration_s: f64,
    /// Successful calls (stream messages for `stream`).
    pub requests: u64,
    /// Actions answered (requests × batch for `get-actions`).
    pub actions: u64,
    /// Failed calls.
    pub errors: u64,
    /// Successful calls per second.
    pub qps: f64,
    /// Actions per second.
    pub actions_per_s: f64,
    /// Median latency, microseconds.
    pub p50_us: u64,
    /// 99th percentile latency, microseconds.
    pub p99_us: u64,
    /// 99.9th percentile latency, microseconds.
    pub p999_us: u64,
    /// Largest latency seen, microseconds.
    pub max_us: u64,
    /// Mean latency, microseconds.
    pub mean_us: f64,
    /// The distinct error messages seen, most frequent first (at most
    /// [`MAX_ERROR_MESSAGES`]; the rest are counted under one entry).
    pub error_messages: Vec<ErrorCount>,
    /// Where the machine's CPU time went while it was measured (`null` off Linux): with the
    /// server on the same machine, a tail under heavy steal is the host's, not the service's.
    pub machine_cpu: Option<CpuShares>,
}

/// Distinct error messages a load-test report lists.
pub const MAX_ERROR_MESSAGES: usize = 10;

/// One error message of a load test and how often it was seen.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ErrorCount {
    /// The message (the gRPC code and text, or the stream's error reply).
    pub message: String,
    /// Calls that failed with it.
    pub count: u64,
}

/// The report's list: most frequent first, then by text; past the cap, one summed entry.
fn error_list(seen: HashMap<String, u64>) -> Vec<ErrorCount> {
    let mut all: Vec<ErrorCount> = seen
        .into_iter()
        .map(|(message, count)| ErrorCount { message, count })
        .collect();
    all.sort_by(|a, b| {
        b.count
            .cmp(&a.count)
            .then_with(|| a.message.cmp(&b.message))
    });
    if all.len() > MAX_ERROR_MESSAGES {
        let rest: Vec<ErrorCount> = all.split_off(MAX_ERROR_MESSAGES);
        all.push(ErrorCount {
            message: format!("({} other messages)", rest.len()),
            count: rest.iter().map(|e| e.count).sum(),
        });
    }
    all
}

/// One caller's tallies.
struct CallerResult {
    hist: Histogram<u64>,
    ok: u64,
    errors: u64,
    messages: HashMap<String, u64>,
}

/// A fixed pool of states drawn uniformly from the box, so sampling costs nothing in the loop.
fn state_pool(args: &LoadtestArgs, caller: usize) -> Result<Vec<Vec<f64>>, ClientError> {
    if args.state.is_empty() {
        return Err(ClientError::BadArgument {
            arg: "state",
            reason: "give the centre of the state box, e.g. --state 0,0,0".into(),
        });
    }
    let spread: Vec<f64> = match args.spread.len() {
        1 => vec![args.spread[0]; args.state.len()],
        n if n == args.state.len() => args.spread.clone(),
        n => {
            return Err(ClientError::BadArgument {
                arg: "spread",
                reason: format!("{n} values for {} state dimensions", args.state.len()),
            })
        }
    };
    let mut rng = StdRng::seed_from_u64(args.seed.wrapping_add(caller as u64));
    Ok((0..1024)
        .map(|_| {
            args.state
                .iter()
                .zip(&spread)
                .map(|(c, h)| c + h * (2.0 * rng.random::<f64>() - 1.0))
                .collect()
        })
        .collect())
}

fn new_histogram() -> Histogram<u64> {
    // 1 µs .. 60 s at 3 significant figures; the bounds are constants that hdrhistogram accepts.
    Histogram::new_with_bounds(1, 60_000_000, 3).unwrap_or_else(|_| Histogram::new(3).unwrap())
}

async fn run_caller(
    channel: AuthedChannel,
    args: LoadtestArgs,
    pool: Vec<Vec<f64>>,
    warmup_end: Instant,
    end: Instant,
) -> CallerResult {
    let mut client = PlannerClient::new(channel.clone());
    let mut res = CallerResult {
        hist: new_histogram(),
        ok: 0,
        errors: 0,
        messages: HashMap::new(),
    };
    let request = |i: usize| ActionRequest {
        policy: args.policy.clone(),
        state: pool[i % pool.len()].clone(),
        feature: args.feature.clone(),
        request_id: String::new(),
    };
    let record = |res: &mut CallerResult, start: Instant, outcome: Result<(), String>| {
        if start < warmup_end {
            return;
        }
        match outcome {
            Ok(()) => {
                res.ok += 1;
                res.hist
                    .saturating_record(start.elapsed().as_micros().max(1) as u64);
            }
            Err(e) => {
                res.errors += 1;
                *res.messages.entry(e).or_default() += 1;
            }
        }
    };
    let mut i = 0usize;
    match args.rpc {
        LoadRpc::GetAction => {
            while Instant::now() < end {
                let start = Instant::now();
                let out = client.get_action(request(i)).await;
                record(&mut res, start, out.map(drop).map_err(|s| s.to_string()));
                i += 1;
            }
        }
        LoadRpc::GetActions => {
            while Instant::now() < end {
                let requests = (0..args.batch).map(|j| request(i + j)).collect();
                let start = Instant::now();
                let out = client
                    .get_actions(ActionBatch {
                        policy: args.policy.clone(),
                        requests,
                    })
                    .await;
                record(&mut res, start, out.map(drop).map_err(|s| s.to_string()));
                i += args.batch;
            }
        }
        LoadRpc::Stream => {
            let (tx, rx) = mpsc::channel(1);
            let mut replies = match client.stream_actions(ReceiverStream::new(rx)).await {
                Ok(r) => r.into_inner(),
                Err(s) => {
                    res.errors += 1;
                    res.messages.insert(s.to_string(), 1);
                    return res;
                }
            };
            while Instant::now() < end {
                let start = Instant::now();
                if tx.send(request(i)).await.is_err() {
                    record(&mut res, start, Err("stream closed by the server".into()));
                    break;
                }
                // A message-level error leaves the stream open; a transport error ends it.
                let (out, ended) = match replies.message().await {
                    Ok(Some(r)) => match r.error {
                        None => (Ok(()), false),
                        Some(e) => (
                            Err(format!("{} ({}): {}", e.reason, e.code, e.message)),
                            false,
                        ),
                    },
                    Ok(None) => (Err("stream ended by the server".to_owned()), true),
                    Err(s) => (Err(s.to_string()), true),
                };
                record(&mut res, start, out);
                if ended {
                    break;
                }
                i += 1;
            }
        }
        LoadRpc::HealthCheck => {
            let mut health = HealthClient::new(channel);
            while Instant::now() < end {
                let start = Instant::now();
                let out = health
                    .check(HealthCheckRequest {
                        service: PLANNER_SERVICE.into(),
                    })
                    .await;
                let out = match out {
                    Ok(r) if r.get_ref().status() == ServingStatus::Serving => Ok(()),
                    Ok(r) => Err(format!("health: {:?}", r.get_ref().status())),
                    Err(s) => Err(s.to_string()),
                };
                record(&mut res, start, out);
            }
        }
    }
    res
}

/// Run `causalnav loadtest` and return the report.
pub async fn run_loadtest(args: &LoadtestArgs) -> Result<LoadtestReport, ClientError> {
    if args.concurrency == 0 || args.connections == 0 || args.batch == 0 {
        return Err(ClientError::BadArgument {
            arg: "concurrency",
            reason: "concurrency, connections and batch must be at least 1".into(),
        });
    }
    if !(args.duration_secs > 0.0 && args.duration_secs <= 3600.0) {
        return Err(ClientError::BadArgument {
            arg: "duration-secs",
            reason: "must be in (0, 3600]".into(),
        });
    }
    let mut clients = Vec::with_capacity(args.connections);
    for _ in 0..args.connections {
        clients.push(args.conn.connect_channel().await?);
    }
    let warmup_end = Instant::now() + Duration::from_secs(1);
    let end = warmup_end + Duration::from_secs_f64(args.duration_secs);
    let mut tasks = Vec::with_capacity(args.concurrency);
    for c in 0..args.concurrency {
        let pool = state_pool(args, c)?;
        let client = clients[c % clients.len()].clone();
        tasks.push(tokio::spawn(run_caller(
            client,
            args.clone(),
            pool,
            warmup_end,
            end,
        )));
    }
    tokio::time::sleep_until(warmup_end.into()).await;
    let cpu_start = CpuTicks::read();
    let mut hist = new_histogram();
    let (mut ok, mut errors, mut messages) = (0u64, 0u64, HashMap::<String, u64>::new());
    for t in tasks {
        match t.await {
            Ok(r) => {
                // Histograms of identical bounds always add.
                let _ = hist.add(&r.hist);
                ok += r.ok;
                errors += r.errors;
                for (m, n) in r.messages {
                    *messages.entry(m).or_default() += n;
                }
            }
            Err(e) => {
                errors += 1;
                *messages.entry(e.to_string()).or_default() += 1;
            }
        }
    }
    let machine_cpu = cpu_start
        .zip(CpuTicks::read())
        .and_then(|(a, b)| a.shares_until(&b));
    let error_messages = error_list(messages);
    if ok == 0 {
        return Err(ClientError::NothingSucceeded {
            first: error_messages
                .first()
                .map_or_else(|| "no calls were made".into(), |e| e.message.clone()),
        });
    }
    let secs = args.duration_secs;
    let per_call = if args.rpc == LoadRpc::GetActions {
        args.batch as u64
    } else {
        1
    };
    Ok(LoadtestReport {
        rpc: args.rpc,
        concurrency: args.concurrency,
        connections: args.connections,
        duration_s: secs,
        requests: ok,
        actions: ok * per_call,
        errors,
        qps: ok as f64 / secs,
        actions_per_s: (ok * per_call) as f64 / secs,
        p50_us: hist.value_at_quantile(0.50),
        p99_us: hist.value_at_quantile(0.99),
        p999_us: hist.value_at_quantile(0.999),
        max_us: hist.max(),
        mean_us: hist.mean(),
        error_messages,
        machine_cpu,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::{self, ServeConfig};

    fn args(grpc_url: String, rpc: LoadRpc, policy: &str) -> LoadtestArgs {
        LoadtestArgs {
            conn: Connection {
                grpc_url,
                token: None,
                tls_ca: None,
                tls_cert: None,
                tls_key: None,
            },
            policy: policy.into(),
            rpc,
            concurrency: 4,
            connections: 2,
            duration_secs: 0.3,
            batch: 4,
            state: vec![0.0, 0.0],
            spread: vec![1.0],
            feature: vec![0.5],
            seed: 1,
        }
    }

    /// The health baseline runs against a real server, and failures are listed by message
    /// with their counts instead of being reduced to the first one.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_health_baseline_succeeds_and_errors_are_counted_by_message() {
        let dir = tempfile::tempdir().unwrap();
        let mut config =
            ServeConfig::ephemeral(format!("sqlite:{}", dir.path().join("t.db").display()));
        config.insecure_no_auth = true;
        config.workers = 0;
        let server = serve::start(config).await.unwrap();
        let url = server.grpc_url();
        let report = run_loadtest(&args(url.clone(), LoadRpc::HealthCheck, "unused"))
            .await
            .unwrap();
        assert!(report.requests > 0 && report.errors == 0, "{report:?}");
        assert!(report.max_us >= report.p999_us && report.p999_us >= report.p50_us);
        #[cfg(target_os = "linux")]
        {
            let cpu = report.machine_cpu.expect("/proc is read on Linux");
            assert!(
                (cpu.busy + cpu.steal + cpu.idle - 1.0).abs() < 1e-9,
                "{cpu:?}"
            );
        }
        let Err(ClientError::NothingSucceeded { first }) =
            run_loadtest(&args(url, LoadRpc::GetAction, "nosuch")).await
        else {
            panic!("a missing policy cannot succeed");
        };
        assert!(first.contains("policy `nosuch` not found"), "{first}");
        server.shutdown().await.unwrap();
    }

    #[test]
    fn the_error_list_is_sorted_and_capped() {
        let mut seen: HashMap<String, u64> = (0..12).map(|i| (format!("e{i:02}"), 1)).collect();
        seen.insert("often".into(), 5);
        let list = error_list(seen);
        assert_eq!(list.len(), MAX_ERROR_MESSAGES + 1);
        assert_eq!(
            list[0],
            ErrorCount {
                message: "often".into(),
                count: 5
            }
        );
        assert_eq!(list[1].message, "e00");
        assert_eq!(
            list[MAX_ERROR_MESSAGES],
            ErrorCount {
                message: "(3 other messages)".into(),
                count: 3
            }
        );
    }
}
