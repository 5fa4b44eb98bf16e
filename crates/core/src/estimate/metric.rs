//! The scaled u-space metric: per-dimension scales, wrapped angles, excluded dimensions (§3.2).
use super::dataset::Dataset;
use super::frames::wrap_angle;
use super::settings::ValidEstimatorSettings;
use std::f64::consts::PI;

/// Euclidean distance in scaled u = (s, c) space with wrapped angle dimensions (docs/design.md §3.2).
///
/// Excluded dimensions (scale = ∞) are dropped, so the metric's own coordinates are the
/// included dimensions only, each divided by its scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Metric {
    u_dim: usize,
    state_dim: usize,
    dims: Vec<usize>,
    inv_scale: Vec<f64>,
    period: Vec<f64>,
    scales: Vec<f64>,
}

impl Metric {
    /// Build the metric for `data` with the settings' scale override, or per-dimension standard
    /// deviations by default. A constant dimension (standard deviation 0) gets scale 1: every
    /// scale then gives the same neighbourhoods among the data.
    pub fn new(data: &Dataset, settings: &ValidEstimatorSettings) -> Self {
        let ds = data.state_dim();
        let dc = data.feature_dim();
        let angle = data.schema.angle_mask();
        let scales: Vec<f64> = match &settings.settings().scale {
            Some(s) => s.clone(),
            None => (0..ds + dc)
                .map(|j| {
                    let sd = column_std(data, j, j < ds && angle[j]);
                    if sd > 0.0 && sd.is_finite() {
                        sd
                    } else {
                        1.0
                    }
                })
                .collect(),
        };
        let excluded = settings.excluded();
        let dims: Vec<usize> = (0..ds + dc).filter(|&j| !excluded[j]).collect();
        let inv_scale = dims.iter().map(|&j| 1.0 / scales[j]).collect();
        let period = dims
            .iter()
            .map(|&j| {
                if j < ds && angle[j] {
                    2.0 * PI / scales[j]
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let scales = (0..ds + dc)
            .map(|j| {
                if excluded[j] {
                    f64::INFINITY
                } else {
                    scales[j]
                }
            })
            .collect();
        Self {
            u_dim: ds + dc,
            state_dim: ds,
            dims,
            inv_scale,
            period,
            scales,
        }
    }

    /// Number of metric (included) dimensions.
    pub fn dims(&self) -> usize {
        self.dims.len()
    }

    /// Number of u dimensions (state then feature).
    pub fn u_dim(&self) -> usize {
        self.u_dim
    }

    /// Scale per u-dimension, `∞` for excluded ones.
    pub fn scales(&self) -> &[f64] {
        &self.scales
    }

    /// The u-dimension behind each metric coordinate.
    pub fn included(&self) -> &[usize] {
        &self.dims
    }

    /// Period of each metric coordinate in scaled units (`∞` for linear dimensions).
    pub fn periods(&self) -> &[f64] {
        &self.period
    }

    /// Is metric coordinate `m` a state dimension (rather than a feature)?
    pub fn is_state(&self, m: usize) -> bool {
        self.dims[m] < self.state_dim
    }

    /// Scaled coordinates of `u` (length `u_dim`) into `out` (length `dims()`); angles are
    /// wrapped first, so each angle coordinate lies in (−P/2, P/2].
    pub fn project(&self, u: &[f64], out: &mut [f64]) {
        for (m, &j) in self.dims.iter().enumerate() {
            let x = if self.period[m].is_finite() {
                wrap_angle(u[j])
            } else {
                u[j]
            };
            out[m] = x * self.inv_scale[m];
        }
    }

    /// Scaled coordinates of a point given as separate state and feature slices.
    pub fn project_parts(&self, s: &[f64], c: &[f64], out: &mut [f64]) {
        for (m, &j) in self.dims.iter().enumerate() {
            let raw = if j < self.state_dim {
                s[j]
            } else {
                c[j - self.state_dim]
            };
            let x = if self.period[m].is_finite() {
                wrap_angle(raw)
            } else {
                raw
            };
            out[m] = x * self.inv_scale[m];
        }
    }

    /// Squared wrapped distance between two projected points.
    pub fn dist2(&self, a: &[f64], b: &[f64]) -> f64 {
        wrapped_dist2(a, b, &self.period)
    }
}

/// Squared Euclidean distance with per-coordinate periods (`∞` = not periodic).
pub fn wrapped_dist2(a: &[f64], b: &[f64], period: &[f64]) -> f64 {
    let mut s = 0.0;
    for ((&x, &y), &p) in a.iter().zip(b).zip(period) {
        let mut d = (x - y).abs();
        if d > 0.5 * p {
            d = p - d;
        }
        s += d * d;
    }
    s
}

fn column_std(data: &Dataset, j: usize, wrap: bool) -> f64 {
    let ds = data.state_dim();
    let dc = data.feature_dim();
    let value = |i: usize| {
        let x = if j < ds {
            data.state[i * ds + j]
        } else {
            data.feature[i * dc + (j - ds)]
        };
        if wrap {
            wrap_angle(x)
        } else {
            x
        }
    };
    let n = data.len as f64;
    let mean = (0..data.len).map(value).sum::<f64>() / n;
    let var = (0..data.len)
        .map(|i| (value(i) - mean).powi(2))
        .sum::<f64>()
        / n;
    var.sqrt()
}
