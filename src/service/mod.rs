//! The service core: the use-cases both front ends perform (create and read datasets, upload,
//! estimate moments, submit and cancel jobs, resolve and answer policies, upload and load
//! maps), over one store, the policy and map caches, the metrics and the limits (docs/design.md
//! §5).
//!
//! REST handlers and RPCs parse their request, call one method here and map the result; the
//! logic lives here, and every failure is a [`ServiceError`] with its typed cause.
use std::sync::Arc;

use tokio_util::sync::CancellationToken;

use crate::jobs::JobWaker;
use crate::store::Store;

mod datasets;
mod error;
mod jobs;
mod maps;
mod metrics;
mod moments;
mod policies;
mod slices;

pub use error::ServiceError;
pub use jobs::{JOB_WATCH_PERIOD, WATCHED_JOBS};
pub use maps::{MapCache, NPY_CONTENT_TYPE, RAW_MAP_CONTENT_TYPE};
pub use metrics::{Metrics, MetricsError};
pub use moments::{EstimatorCache, MomentsAnswer};
pub use policies::{ActionOutcome, PolicyCache, PolicyMeta, PolicyRef, ServedPolicy};
pub use slices::{
    Coverage, CoverageCells, PolicySlice, SliceAxis, SliceRequest, MAX_COVERAGE_POINTS, MAX_GRID,
};

/// Request-size limits, all configurable (`serve --help`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted upload body in bytes (413 above).
    pub max_upload_bytes: u64,
    /// Most points one synchronous `/moments` request may ask for.
    pub max_moment_points: usize,
    /// Most states one `GetActions` call may carry.
    pub max_batch: usize,
    /// Most supporting states a submitted job may ask for (docs/design.md §4.9).
    pub max_support_states: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_upload_bytes: crate::defaults::MAX_UPLOAD_BYTES,
            max_moment_points: crate::defaults::MAX_MOMENT_POINTS,
            max_batch: crate::defaults::MAX_BATCH,
            max_support_states: crate::defaults::MAX_SUPPORT_STATES,
        }
    }
}

struct ServiceInner {
    store: Arc<dyn Store>,
    policies: PolicyCache,
    estimators: EstimatorCache,
    maps: MapCache,
    metrics: Metrics,
    limits: Limits,
    required_policies: Vec<String>,
    shutdown: CancellationToken,
    waker: Option<JobWaker>,
    /// Serialises cache misses so that concurrent first queries decode a version once.
    load_lock: tokio::sync::Mutex<()>,
}

/// The shared service core. Cloning is one `Arc` increment.
#[derive(Clone)]
pub struct Service {
    inner: Arc<ServiceInner>,
}

impl Service {
    /// A core over `store`; `required_policies` must be loaded before `/readyz` says ready.
    pub fn new(
        store: Arc<dyn Store>,
        metrics: Metrics,
        limits: Limits,
        required_policies: Vec<String>,
        shutdown: CancellationToken,
        waker: Option<JobWaker>,
    ) -> Self {
        Self {
            inner: Arc::new(ServiceInner {
                store,
                policies: PolicyCache::default(),
                estimators: EstimatorCache::default(),
                maps: MapCache::default(),
                metrics,
                limits,
                required_policies,
                shutdown,
                waker,
                load_lock: tokio::sync::Mutex::new(()),
            }),
        }
    }

    /// The durable store.
    pub fn store(&self) -> &Arc<dyn Store> {
        &self.inner.store
    }

    /// The request-size limits.
    pub fn limits(&self) -> &Limits {
        &self.inner.limits
    }

    /// The metrics registry.
    pub fn metrics(&self) -> &Metrics {
        &self.inner.metrics
    }

    /// The in-memory policy cache.
    pub fn policies(&self) -> &PolicyCache {
        &self.inner.policies
    }

    /// Built moment estimators kept for repeated `/moments` requests.
    pub fn estimators(&self) -> &EstimatorCache {
        &self.inner.estimators
    }

    /// Cancelled when the server starts shutting down.
    pub fn shutdown_token(&self) -> &CancellationToken {
        &self.inner.shutdown
    }

    /// Readiness (docs/design.md §5, "readiness is not liveness"): the store answers and every required
    /// policy is in the cache. `Err` names what is missing.
    pub async fn ready(&self) -> Result<(), ServiceError> {
        if self.inner.shutdown.is_cancelled() {
            return Err(ServiceError::Unavailable {
                reason: "shutting down".into(),
            });
        }
        self.inner
            .store
            .ping()
            .await
            .map_err(|e| ServiceError::Unavailable {
                reason: format!("store unreachable: {e}"),
            })?;
        let missing: Vec<&str> = self
            .inner
            .required_policies
            .iter()
            .filter(|n| self.inner.policies.current(n).is_none())
            .map(String::as_str)
            .collect();
        if !missing.is_empty() {
            return Err(ServiceError::Unavailable {
                reason: format!("required policies not loaded: {}", missing.join(", ")),
            });
        }
        Ok(())
    }
}

/// Milliseconds since the Unix epoch as RFC 3339 UTC (`2026-12-13T06:15:00.000Z`).
pub fn rfc3339(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let millis = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Howard Hinnant's civil-from-days algorithm (proleptic Gregorian calendar).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::rfc3339;

    #[test]
    fn formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        // 2000-02-29 12:34:56.789 UTC, a leap day in a century leap year.
        assert_eq!(rfc3339(951_827_696_789), "2000-02-29T12:34:56.789Z");
        assert_eq!(rfc3339(1_797_142_500_000), "2026-12-13T06:15:00.000Z");
    }
}
