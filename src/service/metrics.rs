//! Prometheus metrics: request latency per REST route and per RPC, job durations, queue depth.
//! The registry lives with the service; `api::metrics` times requests into it.
use prometheus::{
    exponential_buckets, Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGauge,
    IntGaugeVec, Opts, Registry, TextEncoder,
};
use thiserror::Error;

/// A metric could not be created or registered (a programming error caught at start).
#[derive(Debug, Error)]
#[error("metrics: {0}")]
pub struct MetricsError(#[from] prometheus::Error);

/// The service's metrics and the registry that `/metrics` renders.
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    /// REST request latency in seconds, by method, matched route and status.
    pub http_latency: HistogramVec,
    /// gRPC call latency in seconds (to the response head), by method and gRPC code.
    pub rpc_latency: HistogramVec,
    /// Per-message latency inside `StreamActions`, in seconds.
    pub stream_message_latency: HistogramVec,
    /// Actions answered, by RPC or route.
    pub actions_answered: IntCounterVec,
    /// Job run time in seconds, by kind and final status.
    pub job_duration: HistogramVec,
    /// Jobs waiting in the queue (refreshed from the store).
    pub queue_depth: IntGauge,
    /// Current version of each cached policy.
    pub policy_version: IntGaugeVec,
}

impl Metrics {
    /// Create and register every metric in a fresh registry.
    pub fn new() -> Result<Self, MetricsError> {
        let registry = Registry::new_custom(Some("causalnav".into()), None)?;
        // 25 µs .. ~13 s, doubling: control-rate queries sit at the bottom, REST uploads at the top.
        let latency = exponential_buckets(25e-6, 2.0, 20)?;
        let http_latency = HistogramVec::new(
            HistogramOpts::new(
                "http_request_duration_seconds",
                "REST request latency by route",
            )
            .buckets(latency.clone()),
            &["method", "route", "status"],
        )?;
        let rpc_latency = HistogramVec::new(
            HistogramOpts::new(
                "grpc_request_duration_seconds",
                "gRPC call latency by method",
            )
            .buckets(latency.clone()),
            &["method", "code"],
        )?;
        let stream_message_latency = HistogramVec::new(
            HistogramOpts::new(
                "grpc_stream_message_duration_seconds",
                "Time to answer one message of a streaming RPC",
            )
            .buckets(latency),
            &["method"],
        )?;
        let actions_answered = IntCounterVec::new(
            Opts::new("actions_answered_total", "Action queries answered"),
            &["via"],
        )?;
        let job_duration = HistogramVec::new(
            HistogramOpts::new("job_duration_seconds", "Job run time by kind and outcome")
                .buckets(exponential_buckets(0.05, 2.0, 18)?),
            &["kind", "status"],
        )?;
        let queue_depth = IntGauge::new("job_queue_depth", "Jobs waiting to be claimed")?;
        let policy_version = IntGaugeVec::new(
            Opts::new(
                "policy_version",
                "The version each cached policy name points to",
            ),
            &["policy"],
        )?;
        registry.register(Box::new(http_latency.clone()))?;
        registry.register(Box::new(rpc_latency.clone()))?;
        registry.register(Box::new(stream_message_latency.clone()))?;
        registry.register(Box::new(actions_answered.clone()))?;
        registry.register(Box::new(job_duration.clone()))?;
        registry.register(Box::new(queue_depth.clone()))?;
        registry.register(Box::new(policy_version.clone()))?;
        Ok(Self {
            registry,
            http_latency,
            rpc_latency,
            stream_message_latency,
            actions_answered,
            job_duration,
            queue_depth,
            policy_version,
        })
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> Result<String, MetricsError> {
        let mut buf = Vec::new();
        TextEncoder::new().encode(&self.registry.gather(), &mut buf)?;
        // The text encoder writes UTF-8 only; a lossy conversion cannot lose anything here.
        Ok(String::from_utf8_lossy(&buf).into_owned())
    }
}
