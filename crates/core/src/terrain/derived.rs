//! Features a dataset schema derives from its elevation map at the row's pose (docs/design.md
//! §2.2): filled in where a row omits them, checked where it carries them, and computed for the
//! planner's supporting states and for queries that send only a state.
use super::{ElevationMap, MapFeature, OutOfMap};
use crate::estimate::{PoseIndex, Schema};
use thiserror::Error;

/// How far a logged map feature may differ from the map's value at the row's pose:
/// `|logged − map| ≤ DERIVED_TOLERANCE · max(1, |map|)`. The map is stored as f32, so a client
/// that computes from the same map agrees to ~1e-6; the slack is for a robot's own copy of the
/// terrain, resampled or interpolated differently, not for a different map.
pub const DERIVED_TOLERANCE: f64 = 1e-2;

/// Why a row's features cannot be completed from the map.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DerivedError {
    /// The feature vector has neither the full length nor the logged-only length.
    #[error(
        "has {got} values; expected {full} (every feature) or {logged} (the logged ones, the \
         map fills the rest)"
    )]
    Length {
        /// Values given.
        got: usize,
        /// Every feature.
        full: usize,
        /// The features that are not derived from the map.
        logged: usize,
    },
    /// The pose is off the map, so its features cannot be derived.
    #[error("the pose is off the map: {0}")]
    OutOfMap(OutOfMap),
    /// A carried map feature disagrees with the map beyond the tolerance.
    #[error(
        "feature `{feature}` is {given} but the map gives {map} at this pose (tolerance \
         1e-2 · max(1, |map|))"
    )]
    Disagrees {
        /// The feature's name.
        feature: String,
        /// The value the row carried.
        given: f64,
        /// The map's value.
        map: f64,
    },
}

/// The map-derived part of a schema's features, resolved once (docs/design.md §2.2).
#[derive(Debug, Clone, PartialEq)]
pub struct DerivedFeatures {
    /// Position in the feature vector and what is derived there, in order.
    slots: Vec<(usize, MapFeature)>,
    /// The derived features alone, in order, for one `features_at` call.
    kinds: Vec<MapFeature>,
    /// Feature names, for errors.
    names: Vec<String>,
    pose: PoseIndex,
    full: usize,
}

impl DerivedFeatures {
    /// The derived features of a validated schema; `None` when it derives none.
    pub fn of(schema: &Schema) -> Option<Self> {
        let slots: Vec<_> = schema.map_features().collect();
        if slots.is_empty() {
            return None;
        }
        Some(Self {
            kinds: slots.iter().map(|&(_, m)| m).collect(),
            slots,
            names: schema.features.iter().map(|f| f.name.clone()).collect(),
            pose: schema.pose_index()?,
            full: schema.feature_dim(),
        })
    }

    /// Number of features in all.
    pub fn full_dim(&self) -> usize {
        self.full
    }

    /// Number of features a row or query logs itself.
    pub fn logged_dim(&self) -> usize {
        self.full - self.slots.len()
    }

    /// The derived features in order.
    pub fn kinds(&self) -> &[MapFeature] {
        &self.kinds
    }

    /// The map's values of the derived features at `state`'s pose, into `out`
    /// (`kinds().len()` values).
    pub fn derive(
        &self,
        map: &ElevationMap,
        state: &[f64],
        out: &mut [f64],
    ) -> Result<(), OutOfMap> {
        let p = &self.pose;
        map.features_at(&self.kinds, state[p.x], state[p.y], state[p.heading], out)
    }

    /// The full feature vector at `state`: `given` either holds every feature (the derived
    /// ones are checked against the map) or only the logged ones (the map fills the rest).
    /// Pass the state as the schema orders it; its length is the caller's to check.
    pub fn complete(
        &self,
        map: &ElevationMap,
        state: &[f64],
        given: &[f64],
    ) -> Result<Vec<f64>, DerivedError> {
        let mut derived = [0.0; 16];
        let mut heap;
        let values: &mut [f64] = if self.kinds.len() <= derived.len() {
            &mut derived[..self.kinds.len()]
        } else {
            heap = vec![0.0; self.kinds.len()];
            &mut heap
        };
        if given.len() == self.full {
            self.derive(map, state, values)
                .map_err(DerivedError::OutOfMap)?;
            for (&(k, _), &m) in self.slots.iter().zip(values.iter()) {
                if !((given[k] - m).abs() <= DERIVED_TOLERANCE * m.abs().max(1.0)) {
                    return Err(DerivedError::Disagrees {
                        feature: self.names[k].clone(),
                        given: given[k],
                        map: m,
                    });
                }
            }
            return Ok(given.to_vec());
        }
        if given.len() != self.logged_dim() {
            return Err(DerivedError::Length {
                got: given.len(),
                full: self.full,
                logged: self.logged_dim(),
            });
        }
        self.derive(map, state, values)
            .map_err(DerivedError::OutOfMap)?;
        let mut out = Vec::with_capacity(self.full);
        let (mut logged, mut slot) = (given.iter(), 0);
        for k in 0..self.full {
            if slot < self.slots.len() && self.slots[slot].0 == k {
                out.push(values[slot]);
                slot += 1;
            } else if let Some(&v) = logged.next() {
                out.push(v);
            }
        }
        Ok(out)
    }
}
