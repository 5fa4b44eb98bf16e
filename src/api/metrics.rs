//! Prometheus metrics: request latency per REST route and per RPC, job durations, queue depth.
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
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

/// axum middleware recording `http_latency` under the matched route template (not the raw path,
/// so ids do not explode the label set).
pub async fn track_http(State(metrics): State<Metrics>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().as_str().to_owned();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let resp = next.run(req).await;
    metrics
        .http_latency
        .with_label_values(&[method.as_str(), route.as_str(), resp.status().as_str()])
        .observe(start.elapsed().as_secs_f64());
    resp
}

/// A tower layer recording `rpc_latency` for every gRPC call, including calls the auth interceptor
/// rejects.
#[derive(Clone)]
pub struct GrpcMetricsLayer {
    metrics: Metrics,
}

impl GrpcMetricsLayer {
    /// A layer writing into `metrics`.
    pub fn new(metrics: Metrics) -> Self {
        Self { metrics }
    }
}

impl<S> tower::Layer<S> for GrpcMetricsLayer {
    type Service = GrpcMetricsService<S>;
    fn layer(&self, inner: S) -> Self::Service {
        GrpcMetricsService {
            inner,
            metrics: self.metrics.clone(),
        }
    }
}

/// The service produced by [`GrpcMetricsLayer`].
#[derive(Clone)]
pub struct GrpcMetricsService<S> {
    inner: S,
    metrics: Metrics,
}

impl<S, B, RB> tower::Service<axum::http::Request<B>> for GrpcMetricsService<S>
where
    S: tower::Service<axum::http::Request<B>, Response = axum::http::Response<RB>> + Send,
    S::Future: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: axum::http::Request<B>) -> Self::Future {
        let start = Instant::now();
        // "/causalnav.v1.Planner/GetAction" → "causalnav.v1.Planner/GetAction"
        let method = req.uri().path().trim_start_matches('/').to_owned();
        let metrics = self.metrics.clone();
        let fut = self.inner.call(req);
        Box::pin(async move {
            let resp = fut.await;
            // A failed call carries `grpc-status` in its head (trailers-only); a successful one
            // puts it in the trailers, so a head without it is a call that started fine.
            let code = match &resp {
                Ok(r) => r
                    .headers()
                    .get("grpc-status")
                    .map(|c| format!("{:?}", tonic::Code::from_bytes(c.as_bytes())))
                    .unwrap_or_else(|| "Ok".to_owned()),
                Err(_) => "TransportError".to_owned(),
            };
            metrics
                .rpc_latency
                .with_label_values(&[method.as_str(), code.as_str()])
                .observe(start.elapsed().as_secs_f64());
            resp
        })
    }
}
