//! Published policies as the front ends serve them: references, the in-memory cache, resolution
//! and answers.
//!
//! A request resolves its policy to one `Arc<ServedPolicy>` and answers every state in it from that
//! Arc, so a version published meanwhile takes effect between requests, never during one (§5.2).
use std::collections::HashMap;
use std::sync::{Arc, RwLock};
use std::time::Duration;

use serde::Serialize;
use utoipa::ToSchema;

use super::{rfc3339, Service, ServiceError};
use crate::store::{MapRef, PolicyVersion, PolicyVersionInfo, StoreError};
use causalnav_core::estimate::ActionSpec;
use causalnav_core::plan::Policy;
use causalnav_core::terrain::{DerivedFeatures, ElevationMap};

/// A parsed policy reference: `name` (the current version) or `name@version`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolicyRef {
    /// The policy name.
    pub name: String,
    /// A pinned version as the request wrote it (`Service::resolve` makes it a `PolicyVersion`;
    /// a number no version can have is a 404 there), or `None` for the current one.
    pub version: Option<u64>,
}

impl PolicyRef {
    /// Parse `name` or `name@version`; the field name is used in the error.
    pub fn parse(text: &str, field: &str) -> Result<Self, ServiceError> {
        let bad = |reason: &str| ServiceError::InvalidArgument {
            field: field.to_owned(),
            reason: reason.to_owned(),
        };
        let (name, version) = match text.rsplit_once('@') {
            Some((n, v)) => {
                let v: u64 = v
                    .parse()
                    .map_err(|_| bad("the part after `@` must be a version number"))?;
                (n, Some(v))
            }
            None => (text, None),
        };
        if name.is_empty() {
            return Err(bad("a policy name is required (`name` or `name@version`)"));
        }
        Ok(Self {
            name: name.to_owned(),
            version,
        })
    }
}

impl std::fmt::Display for PolicyRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.version {
            Some(v) => write!(f, "{}@{}", self.name, v),
            None => f.write_str(&self.name),
        }
    }
}

/// The descriptive part of a published policy version.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PolicyMeta {
    /// The policy name.
    pub name: String,
    /// The immutable version number (1, 2, ...).
    #[schema(value_type = u64)]
    pub version: PolicyVersion,
    /// The dataset it was planned from.
    pub dataset_id: String,
    /// The plan job that published it.
    pub job_id: String,
    /// Publication time, RFC 3339.
    pub created_at: String,
    /// State dimension names, in order.
    pub state_names: Vec<String>,
    /// Feature dimension names, in order.
    pub feature_names: Vec<String>,
    /// Names of the action parameters.
    pub action_params: Vec<String>,
    /// The action set.
    pub actions: Vec<ActionSpec>,
    /// Estimator and planner settings as given to the job.
    #[schema(value_type = Object)]
    pub settings: serde_json::Value,
    /// The elevation map (`name@version`) its dataset derives features from, if any
    /// (docs/design.md §2.2): queries may then send the logged features only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
}

/// A published policy version ready to answer queries.
pub struct ServedPolicy {
    /// Name, version, provenance and schema names.
    pub meta: PolicyMeta,
    /// The solved policy, decoded once per version.
    pub model: Policy,
    /// The features its dataset derives from a map, and the map, for queries that send only
    /// the logged features (docs/design.md §2.2).
    pub terrain: Option<(DerivedFeatures, Arc<ElevationMap>)>,
}

impl std::fmt::Debug for ServedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServedPolicy")
            .field("name", &self.meta.name)
            .field("version", &self.meta.version)
            .finish()
    }
}

/// One answered query, with everything a reply names.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ActionOutcome {
    /// Index of the chosen action.
    pub action: usize,
    /// Its name.
    pub action_name: String,
    /// Its parameters.
    pub action_params: Vec<f64>,
    /// Its score.
    pub value: f64,
    /// Every action's score, in action order; `None` (JSON `null`) where the action has no
    /// score at this state (no estimate there, or a reward that is not finite there).
    pub q_values: Vec<Option<f64>>,
    /// The state lies outside the support.
    pub out_of_support: bool,
    /// The policy version that answered.
    #[schema(value_type = u64)]
    pub policy_version: PolicyVersion,
}

impl ServedPolicy {
    /// Answer one query; the policy checks the point (docs/design.md §2) and its errors name
    /// the field.
    pub fn answer(&self, state: &[f64], feature: &[f64]) -> Result<ActionOutcome, ServiceError> {
        let filled;
        let feature = match &self.terrain {
            // The server looks up what the robot left out. A state the policy would refuse is
            // passed on as it is, for the policy to name the fault.
            Some((derived, map))
                if feature.len() == derived.logged_dim()
                    && state.len() == self.meta.state_names.len()
                    && state.iter().all(|v| v.is_finite()) =>
            {
                filled = derived
                    .complete(map, state, feature)
                    .map_err(ServiceError::Derived)?;
                &filled[..]
            }
            _ => feature,
        };
        let a = self.model.action(state, feature)?;
        let spec = self
            .meta
            .actions
            .get(a.action)
            .ok_or_else(|| ServiceError::Internal {
                reason: format!(
                    "policy {}@{} chose action {} of {}",
                    self.meta.name,
                    self.meta.version,
                    a.action,
                    self.meta.actions.len()
                ),
            })?;
        Ok(ActionOutcome {
            action: a.action,
            action_name: spec.name.clone(),
            action_params: spec.params.clone(),
            value: a.value,
            // The core marks a missing score with NaN; the wire says so explicitly.
            q_values: a
                .q_values
                .iter()
                .map(|q| q.is_finite().then_some(*q))
                .collect(),
            out_of_support: a.out_of_support,
            policy_version: self.meta.version,
        })
    }
}

/// Decoded policy versions in memory: the current version per name and pinned versions.
#[derive(Default)]
pub struct PolicyCache {
    current: RwLock<HashMap<String, Arc<ServedPolicy>>>,
    pinned: RwLock<HashMap<(String, PolicyVersion), Arc<ServedPolicy>>>,
}

/// How many pinned (`name@version`) entries the cache keeps before it forgets them all; they are
/// reloaded from the store on the next miss.
const MAX_PINNED: usize = 64;

impl PolicyCache {
    /// The cached current version of `name`.
    pub fn current(&self, name: &str) -> Option<Arc<ServedPolicy>> {
        // A poisoned lock only means another thread panicked while holding it; the map itself is
        // always in a consistent state because every write is a single insert.
        let map = self.current.read().unwrap_or_else(|p| p.into_inner());
        map.get(name).cloned()
    }

    /// A cached specific version of `name`.
    pub fn version(&self, name: &str, version: PolicyVersion) -> Option<Arc<ServedPolicy>> {
        if let Some(p) = self.current(name).filter(|p| p.meta.version == version) {
            return Some(p);
        }
        let map = self.pinned.read().unwrap_or_else(|p| p.into_inner());
        map.get(&(name.to_owned(), version)).cloned()
    }

    /// Make `policy` the current version of its name unless a newer one is already current.
    /// Returns whether it became current.
    pub fn install_current(&self, policy: Arc<ServedPolicy>) -> bool {
        let mut map = self.current.write().unwrap_or_else(|p| p.into_inner());
        match map.get(&policy.meta.name) {
            Some(old) if old.meta.version >= policy.meta.version => false,
            _ => {
                map.insert(policy.meta.name.clone(), policy);
                true
            }
        }
    }

    /// Keep a pinned version for `name@version` queries.
    pub fn install_pinned(&self, policy: Arc<ServedPolicy>) {
        let mut map = self.pinned.write().unwrap_or_else(|p| p.into_inner());
        if map.len() >= MAX_PINNED {
            map.clear();
        }
        map.insert((policy.meta.name.clone(), policy.meta.version), policy);
    }

    /// `(name, version)` of every cached current policy.
    pub fn current_versions(&self) -> Vec<(String, PolicyVersion)> {
        let map = self.current.read().unwrap_or_else(|p| p.into_inner());
        map.values()
            .map(|p| (p.meta.name.clone(), p.meta.version))
            .collect()
    }
}

impl Service {
    /// Every policy name's current version.
    pub async fn list_policies(&self) -> Result<Vec<PolicyVersionInfo>, ServiceError> {
        Ok(self.inner.store.list_policies().await?)
    }

    /// A policy's current version and all its versions.
    pub async fn policy_versions(
        &self,
        name: &str,
    ) -> Result<(PolicyVersionInfo, Vec<PolicyVersionInfo>), ServiceError> {
        let current = self.inner.store.get_policy(name, None).await?;
        let versions = self.inner.store.list_policy_versions(name).await?;
        Ok((current, versions))
    }

    /// The action of the policy `r` names at one state: resolve, then answer from that version.
    pub async fn answer(
        &self,
        r: &PolicyRef,
        state: &[f64],
        feature: &[f64],
    ) -> Result<ActionOutcome, ServiceError> {
        self.resolve(r).await?.answer(state, feature)
    }

    /// The policy a request names, resolved once: from the cache when it holds that version,
    /// otherwise loaded from the store, decoded and cached.
    pub async fn resolve(&self, r: &PolicyRef) -> Result<Arc<ServedPolicy>, ServiceError> {
        let cache = &self.inner.policies;
        // A number past any version the store can hold names none: not found, like a missing one.
        let version = match r.version {
            Some(v) => Some(PolicyVersion::try_from(v).map_err(|_| {
                ServiceError::Store(StoreError::NotFound {
                    what: "policy version",
                    id: r.to_string(),
                })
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
    ) -> Result<Arc<ServedPolicy>, ServiceError> {
        let store = &self.inner.store;
        let info = store.get_policy(name, version).await?;
        let blob = store.load_policy_blob(name, info.version).await?;
        let dataset = store.get_dataset(info.dataset).await?;
        // Decoding rebuilds the kernel index: CPU work, kept off the async workers.
        let model = tokio::task::spawn_blocking(move || Policy::from_bytes(&blob))
            .await
            .map_err(|e| ServiceError::Internal {
                reason: format!("policy decoder: {e}"),
            })?
            .map_err(|e| ServiceError::Internal {
                reason: format!("stored policy {name}@{} is unreadable: {e}", info.version),
            })?;
        let schema = dataset.schema;
        let terrain = match (DerivedFeatures::of(&schema), schema.map.as_deref()) {
            (Some(derived), Some(pinned)) => {
                let r = MapRef::parse(pinned).map_err(|reason| ServiceError::Internal {
                    reason: format!("dataset {} names map `{pinned}`: {reason}", info.dataset),
                })?;
                Some((derived, self.load_map(&r).await?.1))
            }
            _ => None,
        };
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
                map: schema.map,
            },
            model,
            terrain,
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
    pub async fn refresh(&self) -> Result<(), ServiceError> {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_references() {
        assert_eq!(
            PolicyRef::parse("track", "policy").unwrap(),
            PolicyRef {
                name: "track".into(),
                version: None
            }
        );
        assert_eq!(
            PolicyRef::parse("track@12", "policy").unwrap().version,
            Some(12)
        );
        for bad in ["", "@3", "track@", "track@x", "track@-1"] {
            assert!(
                matches!(
                    PolicyRef::parse(bad, "policy"),
                    Err(ServiceError::InvalidArgument { .. })
                ),
                "{bad}"
            );
        }
    }
}
