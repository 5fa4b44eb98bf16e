//! `AppCore`: the one cloneable core both front ends translate onto (docs/design.md §5).
//!
//! It holds the store, the policy cache, the metrics and the limits. REST handlers and RPCs parse,
//! call a method here and map the result; the logic lives here.
use std::sync::Arc;
use std::time::Duration;

use tokio_util::sync::CancellationToken;
use uuid::Uuid;

use super::error::ApiError;
use super::metrics::Metrics;
use super::moments::EstimatorCache;
use super::policy::{PolicyCache, PolicyMeta, PolicyRef, ServedPolicy};
use crate::jobs::{self, JobSpec, JobWaker, SpecError, SubmitError};
use crate::store::{JobRecord, PolicyVersion, Store, StoreError};
use causalnav_core::plan::Policy;

/// Request-size limits, all configurable (`serve --help`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted upload body in bytes (413 above).
    pub max_upload_bytes: u64,
    /// Most points one synchronous `/moments` request may ask for.
    pub max_moment_points: usize,
    /// Most states one `GetActions` call may carry.
    pub max_batch: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_upload_bytes: 1 << 30,
            max_moment_points: 4096,
            max_batch: 4096,
        }
    }
}

struct CoreInner {
    store: Arc<dyn Store>,
    policies: PolicyCache,
    estimators: EstimatorCache,
    metrics: Metrics,
    limits: Limits,
    required_policies: Vec<String>,
    shutdown: CancellationToken,
    waker: Option<JobWaker>,
    /// Serialises cache misses so that concurrent first queries decode a version once.
    load_lock: tokio::sync::Mutex<()>,
}

/// The shared core. Cloning is one `Arc` increment.
#[derive(Clone)]
pub struct AppCore {
    inner: Arc<CoreInner>,
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { what, id } => ApiError::NotFound { kind: what, id },
            StoreError::LeaseLost { .. }
            | StoreError::UnsupportedUrl { .. }
            | StoreError::Corrupt { .. }
            | StoreError::Migrate(_) => ApiError::Internal {
                reason: e.to_string(),
            },
            StoreError::Database(ref db) => match db {
                sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => {
                    ApiError::Unavailable {
                        reason: e.to_string(),
                    }
                }
                _ => ApiError::Internal {
                    reason: e.to_string(),
                },
            },
        }
    }
}

impl From<SpecError> for ApiError {
    fn from(e: SpecError) -> Self {
        let field = match &e {
            SpecError::Shape(_) => "body",
            SpecError::PolicyName { .. } => "publish_as",
            SpecError::PointDimension { .. }
            | SpecError::PointNotFinite { .. }
            | SpecError::NoPoints => "points",
            SpecError::ConstantFeature { .. } => "feature",
            SpecError::Estimator(_) => "estimator",
            SpecError::Planner(_) => "planner",
            SpecError::Reward(_) => "planner.reward",
        };
        ApiError::BadRequest {
            field: field.to_owned(),
            reason: e.to_string(),
        }
    }
}

impl AppCore {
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
            inner: Arc::new(CoreInner {
                store,
                policies: PolicyCache::default(),
                estimators: EstimatorCache::default(),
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

    /// Validate a job spec against its dataset, enqueue it and wake a local worker.
    pub async fn submit_job(&self, spec: &JobSpec) -> Result<JobRecord, ApiError> {
        jobs::submit(self.inner.store.as_ref(), spec, self.inner.waker.as_ref())
            .await
            .map_err(|e| match e {
                SubmitError::Spec(s) => ApiError::from(s),
                SubmitError::Store(s) => ApiError::from(s),
            })
    }

    /// Parse a path or body id as a UUID, naming the field on failure.
    pub fn parse_id(field: &str, text: &str) -> Result<Uuid, ApiError> {
        Uuid::parse_str(text).map_err(|_| ApiError::BadRequest {
            field: field.to_owned(),
            reason: format!("`{text}` is not a UUID"),
        })
    }

    /// The policy a request names, resolved once: from the cache when it holds that version,
    /// otherwise loaded from the store, decoded and cached.
    pub async fn resolve(&self, r: &PolicyRef) -> Result<Arc<ServedPolicy>, ApiError> {
        let cache = &self.inner.policies;
        // A number past any version the store can hold names none: not found, like a missing one.
        let version = match r.version {
            Some(v) => Some(PolicyVersion::try_from(v).map_err(|_| ApiError::NotFound {
                kind: "policy version",
                id: r.to_string(),
            })?),
            None => None,
        };
        let hit = match version {
            None => cache.current(&r.name),
            Some(v) => cache.version(&r.name, v),
        };
        if let Some(p) = hit {
            return Ok(p);
        }
        let _guard = self.inner.load_lock.lock().await;
        // Another request may have loaded it while this one waited.
        let hit = match version {
            None => cache.current(&r.name),
            Some(v) => cache.version(&r.name, v),
        };
        if let Some(p) = hit {
            return Ok(p);
        }
        let policy = self.load(&r.name, version).await?;
        match version {
            None => {
                cache.install_current(policy.clone());
                self.note_version(&policy);
            }
            Some(_) => cache.install_pinned(policy.clone()),
        }
        Ok(policy)
    }

    /// Load and decode one stored version (`None` = current) without touching the cache.
    async fn load(
        &self,
        name: &str,
        version: Option<PolicyVersion>,
    ) -> Result<Arc<ServedPolicy>, ApiError> {
        let store = &self.inner.store;
        let info = store.get_policy(name, version).await?;
        let blob = store.load_policy_blob(name, info.version).await?;
        let dataset = store.get_dataset(info.dataset).await?;
        // Decoding rebuilds the kernel index: CPU work, kept off the async workers.
        let model = tokio::task::spawn_blocking(move || Policy::from_bytes(&blob))
            .await
            .map_err(|e| ApiError::Internal {
                reason: format!("policy decoder: {e}"),
            })?
            .map_err(|e| ApiError::Internal {
                reason: format!("stored policy {name}@{} is unreadable: {e}", info.version),
            })?;
        let schema = dataset.schema;
        Ok(Arc::new(ServedPolicy {
            meta: PolicyMeta {
                name: info.name,
                version: info.version,
                dataset_id: info.dataset.to_string(),
                job_id: info.job.map(|j| j.to_string()).unwrap_or_default(),
                created_at: rfc3339(info.created_ms),
                state_names: schema.state.iter().map(|d| d.name.clone()).collect(),
                feature_names: schema.features.iter().map(|d| d.name.clone()).collect(),
                action_params: schema.action_params.clone(),
                actions: schema.actions,
                settings: info.settings,
            },
            model,
        }))
    }

    fn note_version(&self, p: &ServedPolicy) {
        self.inner
            .metrics
            .policy_version
            .with_label_values(&[p.meta.name.as_str()])
            .set(i64::from(p.meta.version));
    }

    /// Follow the store: load every name whose current version moved past the cached one (another
    /// replica or this one published), every required policy not cached yet, and the queue depth.
    pub async fn refresh(&self) -> Result<(), ApiError> {
        let store = &self.inner.store;
        let cache = &self.inner.policies;
        let cached = cache.current_versions();
        for (name, version) in store.current_versions().await? {
            let known = cached.iter().find(|(n, _)| *n == name).map(|(_, v)| *v);
            let wanted = self.inner.required_policies.contains(&name);
            let stale = known.is_some_and(|v| v < version);
            if stale || (known.is_none() && wanted) {
                let p = self.load(&name, Some(version)).await?;
                if cache.install_current(p.clone()) {
                    tracing::info!(policy = %name, version = version.get(), "policy version now current");
                    self.note_version(&p);
                }
            }
        }
        let depth = store.queue_depth().await?;
        self.inner
            .metrics
            .queue_depth
            .set(i64::try_from(depth.queued).unwrap_or(i64::MAX));
        Ok(())
    }

    /// Run `refresh` every `every` until shutdown; failures are logged and retried next tick.
    pub async fn follow_store(self, every: Duration) {
        let mut tick = tokio::time::interval(every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = self.inner.shutdown.cancelled() => return,
                _ = tick.tick() => {
                    if let Err(e) = self.refresh().await {
                        tracing::warn!(error = %e, "policy cache refresh failed");
                    }
                }
            }
        }
    }

    /// Readiness (docs/design.md §5, "readiness is not liveness"): the store answers and every required
    /// policy is in the cache. `Err` names what is missing.
    pub async fn ready(&self) -> Result<(), ApiError> {
        if self.inner.shutdown.is_cancelled() {
            return Err(ApiError::Unavailable {
                reason: "shutting down".into(),
            });
        }
        self.inner
            .store
            .ping()
            .await
            .map_err(|e| ApiError::Unavailable {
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
            return Err(ApiError::Unavailable {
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
