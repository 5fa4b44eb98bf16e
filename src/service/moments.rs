//! Synchronous moment estimation for a bounded batch of points (docs/design.md §5.1), with every
//! §3.4 diagnostic per point and action, and the cache of built estimators behind it.
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use uuid::Uuid;

use super::{Service, ServiceError};
use crate::store::DatasetInfo;
use causalnav_core::estimate::{EstimatorSettings, FailureField, MomentEstimator, MomentField};
use causalnav_core::QueryPoints;

/// Built estimators kept for repeated requests: building one (shifts, indices, propensities) costs
/// far more than answering a batch. Keyed by dataset, its row count (uploads change it) and the
/// settings.
#[derive(Default)]
pub struct EstimatorCache {
    entries: Mutex<VecDeque<(EstimatorKey, Arc<MomentEstimator>)>>,
}

/// Dataset id, its row count, and the estimator settings as JSON.
type EstimatorKey = (Uuid, u64, String);

/// Estimators kept at once; each holds a dataset in memory.
const CACHED_ESTIMATORS: usize = 4;

impl EstimatorCache {
    /// The cached estimator for `key`.
    fn get(&self, key: &EstimatorKey) -> Option<Arc<MomentEstimator>> {
        let entries = self.entries.lock().unwrap_or_else(|p| p.into_inner());
        entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, e)| e.clone())
    }

    /// Keep `est` under `key`, forgetting the oldest entry when full.
    fn put(&self, key: EstimatorKey, est: Arc<MomentEstimator>) {
        let mut entries = self.entries.lock().unwrap_or_else(|p| p.into_inner());
        entries.retain(|(k, _)| *k != key);
        if entries.len() >= CACHED_ESTIMATORS {
            entries.pop_front();
        }
        entries.push_back((key, est));
    }
}

/// The estimate at a batch of points, with the dataset it came from.
pub struct MomentsAnswer {
    /// The dataset as it was when estimated (its schema names the actions).
    pub dataset: DatasetInfo,
    /// μ, σ and diagnostics per point and action.
    pub field: MomentField,
    /// The failure probability per point and action, when the dataset marks failures
    /// (docs/design.md §3.6).
    pub failure: Option<FailureField>,
}

impl Service {
    /// Estimate μ, σ and the diagnostics now at `points` (each the state then the feature).
    pub async fn estimate_moments(
        &self,
        id: Uuid,
        settings: &EstimatorSettings,
        points: &[Vec<f64>],
    ) -> Result<MomentsAnswer, ServiceError> {
        let limit = self.inner.limits.max_moment_points;
        if points.len() > limit {
            return Err(ServiceError::TooManyItems {
                field: "points",
                got: points.len(),
                limit,
            });
        }
        let info = self.inner.store.get_dataset(id).await?;
        let points =
            QueryPoints::from_rows(points, info.schema.state_dim(), info.schema.feature_dim())
                .map_err(ServiceError::Points)?;
        let estimator = self.estimator(&info, settings).await?;
        let with_failures = info.failure_rows > 0;
        let (field, failure) = tokio::task::spawn_blocking(move || {
            let field = estimator.field(&points)?;
            let failure = if with_failures {
                Some(estimator.failure_field(&points)?)
            } else {
                None
            };
            Ok::<_, causalnav_core::estimate::EstimateError>((field, failure))
        })
        .await
        .map_err(|e| ServiceError::Internal {
            reason: format!("estimator worker: {e}"),
        })??;
        Ok(MomentsAnswer {
            dataset: info,
            field,
            failure,
        })
    }

    /// The estimator for the dataset `info` describes, under `settings`: the cached one while
    /// the dataset's row count is unchanged, otherwise built now off the async workers.
    pub(crate) async fn estimator(
        &self,
        info: &DatasetInfo,
        settings: &EstimatorSettings,
    ) -> Result<Arc<MomentEstimator>, ServiceError> {
        let id = info.id;
        let valid = settings.validate(&info.schema)?;
        let key = (
            id,
            info.rows,
            serde_json::to_string(settings).unwrap_or_default(),
        );
        let cache = &self.inner.estimators;
        if let Some(e) = cache.get(&key) {
            return Ok(e);
        }
        let data = Arc::new(self.inner.store.load_dataset(id).await?);
        let e = tokio::task::spawn_blocking(move || MomentEstimator::new(data, valid))
            .await
            .map_err(|e| ServiceError::Internal {
                reason: format!("estimator worker: {e}"),
            })??;
        let e = Arc::new(e);
        cache.put(key, e.clone());
        Ok(e)
    }
}
