//! Moment fields as they were stored before overlap classes and standard errors (policy
//! formats 1–2, moment-field blobs without a header), read so that nothing stored is lost
//! (docs/design.md §3.5, stored formats).
use super::field::{Diagnostics, MomentField, Overlap, ShiftFrame};
use serde::{Deserialize, Serialize};

/// [`Diagnostics`] without `overlap`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LegacyDiagnostics {
    n_a: u32,
    ess: f64,
    e_min: f64,
    e_max: f64,
    n_clipped: u32,
    weight_ratio: f64,
    radius: f64,
    psd_projected: bool,
    unknown: bool,
    defined: bool,
}

/// [`MomentField`] without `mu_se`, holding [`LegacyDiagnostics`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LegacyMomentField {
    points: usize,
    actions: usize,
    dim: usize,
    frame: ShiftFrame,
    mu: Vec<f64>,
    sigma: Vec<f64>,
    diagnostics: Vec<LegacyDiagnostics>,
}

impl From<LegacyMomentField> for MomentField {
    /// The same field: overlap classes follow from `n_a` and `ess`, and no pair has a standard
    /// error (none was computed then).
    fn from(f: LegacyMomentField) -> Self {
        let diagnostics = f
            .diagnostics
            .into_iter()
            .map(|d| Diagnostics {
                n_a: d.n_a,
                ess: d.ess,
                e_min: d.e_min,
                e_max: d.e_max,
                n_clipped: d.n_clipped,
                weight_ratio: d.weight_ratio,
                radius: d.radius,
                psd_projected: d.psd_projected,
                unknown: d.unknown,
                defined: d.defined,
                overlap: Overlap::classify(d.n_a, d.ess),
                // DR was undefined where no neighbour took the action, so nothing stored then
                // is a fallback.
                fallback: false,
            })
            .collect();
        MomentField {
            points: f.points,
            actions: f.actions,
            dim: f.dim,
            frame: f.frame,
            mu_se: vec![f64::NAN; f.mu.len()],
            mu: f.mu,
            sigma: f.sigma,
            diagnostics,
        }
    }
}

impl From<&MomentField> for LegacyMomentField {
    /// The old shape of a field, for tests that write what an earlier version stored.
    fn from(f: &MomentField) -> Self {
        LegacyMomentField {
            points: f.points,
            actions: f.actions,
            dim: f.dim,
            frame: f.frame,
            mu: f.mu.clone(),
            sigma: f.sigma.clone(),
            diagnostics: f
                .diagnostics
                .iter()
                .map(|d| LegacyDiagnostics {
                    n_a: d.n_a,
                    ess: d.ess,
                    e_min: d.e_min,
                    e_max: d.e_max,
                    n_clipped: d.n_clipped,
                    weight_ratio: d.weight_ratio,
                    radius: d.radius,
                    psd_projected: d.psd_projected,
                    unknown: d.unknown,
                    defined: d.defined,
                })
                .collect(),
        }
    }
}
