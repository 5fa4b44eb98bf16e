//! Planner settings with the defaults of DESIGN §4, and their validation.
use super::error::PlanError;
use super::kernel::{tail_radius, KERNEL_TAIL};
use super::reward::RewardSpec;
use serde::{Deserialize, Serialize};

/// How supporting states are laid out inside the bounds (§4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SupportLayout {
    /// A tensor grid with ⌊n^{1/d}⌋ points per dimension (so at most `n` points).
    #[default]
    Grid,
    /// The first `n` points of the Halton sequence (bases 2, 3, 5, …).
    Halton,
}

/// Where and how many supporting states (§4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SupportSpec {
    /// Grid or Halton.
    pub layout: SupportLayout,
    /// Target number of supporting states (DESIGN §7 reference scale: 4096).
    pub n: usize,
    /// Explicit bounds per state dimension; `None` = data bounds widened by `margin`.
    pub bounds: Option<Vec<[f64; 2]>>,
    /// Fraction of the data range added on each side (default 0.25, §4.1).
    pub margin: f64,
}

impl Default for SupportSpec {
    fn default() -> Self {
        Self {
            layout: SupportLayout::Grid,
            n: 4096,
            bounds: None,
            margin: 0.25,
        }
    }
}

/// The kind of pessimism; only the paper's MOReL variant exists (§4.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PessimismKind {
    /// MOReL-style HALT: unknown pairs lead to an absorbing state of value `−κ/(1−γ)`.
    #[default]
    Morel,
}

/// MOReL-style pessimism (§4.5). `epsilon` and `n_min` define `unknown` and are applied by the
/// estimator (its `unknown_epsilon`/`unknown_n_min`); the planner reads the resulting
/// `Diagnostics::unknown` flags and uses `kappa`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pessimism {
    /// Always `morel`.
    #[serde(default)]
    pub kind: PessimismKind,
    /// Radius of the ε-ball in scaled u-space.
    pub epsilon: f64,
    /// Minimum count of transitions with action a inside the ball.
    pub n_min: usize,
    /// HALT penalty per step; `V_halt = −κ/(1−γ)`.
    pub kappa: f64,
}

impl Pessimism {
    /// `V_halt = −κ/(1−γ)` (§4.5).
    pub fn v_halt(&self, gamma: f64) -> f64 {
        -self.kappa / (1.0 - gamma)
    }
}

/// Everything the planner needs besides the problem itself (§4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerSettings {
    /// Supporting-state layout (§4.1).
    pub support: SupportSpec,
    /// ARD lengthscales per state dimension; `None` = `LENGTHSCALE_PER_SPACING` × the mean
    /// spacing of the supporting states per dimension (see `support::derive_lengthscales`).
    pub lengthscales: Option<Vec<f64>>,
    /// Ridge λ of `λI + K` (§4.3). Default 1e-3: at the default lengthscale (2.5 spacings) the
    /// Gram matrix is so ill-conditioned in 2-D and 3-D that λ = 1e-6 lets policy iteration
    /// oscillate on estimated moments (see tests/pipeline.rs); 1e-3 keeps it stable.
    pub lambda: f64,
    /// Discount γ in (0, 1).
    pub gamma: f64,
    /// Policy-iteration cap (default 50, §4.4).
    pub max_iterations: usize,
    /// Relative improvement tolerance of policy iteration (§4.4): a state keeps its current
    /// action unless another one raises Q by more than this fraction of |Q|. Guards against
    /// cycling between actions tied up to rounding; 0 = switch on any strict gain. Default
    /// 1e-12: larger values (1e-6) freeze genuine but tiny gains far from a goal (see
    /// tests/plan_problem.rs) and did not stop the bench problem cycling.
    pub improvement_tolerance: f64,
    /// The reward (§4.6).
    pub reward: RewardSpec,
    /// Optional MOReL pessimism (§4.5).
    pub pessimism: Option<Pessimism>,
    /// Kernel sums for ∇v, ∇²v are truncated at this many lengthscales (§4.7), in planning and
    /// in queries alike so that `action(s_i) = π(s_i)`. Default `tail_radius(KERNEL_TAIL)`
    /// ≈ 6.07: the dropped terms are below 1e-8 of the kernel's peak.
    pub truncation: f64,
    /// Number of nearest supporting states the query interpolates moments from (§4.7).
    pub interpolation_neighbours: usize,
    /// A query farther than this many lengthscales from every supporting state is out of support.
    pub out_of_support_radius: f64,
    /// Feature scales for the u-space distance of the interpolation; `None` = the standard
    /// deviation of the supporting states' features (1 where constant).
    pub feature_scales: Option<Vec<f64>>,
    /// Largest accepted normwise backward error of each solve (§4.3 check).
    pub residual_tolerance: f64,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            support: SupportSpec::default(),
            lengthscales: None,
            lambda: 1e-3,
            gamma: 0.9,
            max_iterations: 50,
            improvement_tolerance: 1e-12,
            reward: RewardSpec::Logged,
            pessimism: None,
            truncation: tail_radius(KERNEL_TAIL),
            interpolation_neighbours: 8,
            out_of_support_radius: 3.0,
            feature_scales: None,
            residual_tolerance: 1e-8,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> PlanError {
    PlanError::InvalidSetting {
        field,
        reason: reason.into(),
    }
}

impl PlannerSettings {
    /// Check every rule a setting alone can break; shapes against a problem are checked there.
    pub fn validate(&self) -> Result<(), PlanError> {
        if self.support.n == 0 {
            return Err(invalid("support.n", "must be at least 1"));
        }
        if !(self.support.margin.is_finite() && self.support.margin >= 0.0) {
            return Err(invalid("support.margin", "must be finite and >= 0"));
        }
        if let Some(l) = &self.lengthscales {
            if l.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(invalid(
                    "lengthscales",
                    "every lengthscale must be finite and > 0",
                ));
            }
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(invalid("lambda", "must be finite and >= 0"));
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(invalid("gamma", "must lie in (0, 1)"));
        }
        if !(self.improvement_tolerance.is_finite() && self.improvement_tolerance >= 0.0) {
            return Err(invalid("improvement_tolerance", "must be finite and >= 0"));
        }
        if self.max_iterations == 0 {
            return Err(invalid("max_iterations", "must be at least 1"));
        }
        if !(self.truncation.is_finite() && self.truncation > 0.0) {
            return Err(invalid("truncation", "must be finite and > 0"));
        }
        if self.interpolation_neighbours == 0 {
            return Err(invalid("interpolation_neighbours", "must be at least 1"));
        }
        if !(self.out_of_support_radius.is_finite() && self.out_of_support_radius > 0.0) {
            return Err(invalid("out_of_support_radius", "must be finite and > 0"));
        }
        if let Some(s) = &self.feature_scales {
            if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(invalid(
                    "feature_scales",
                    "every scale must be finite and > 0",
                ));
            }
        }
        if !(self.residual_tolerance > 0.0) {
            return Err(invalid("residual_tolerance", "must be > 0"));
        }
        if let Some(p) = &self.pessimism {
            if !(p.epsilon.is_finite() && p.epsilon > 0.0) {
                return Err(invalid("pessimism.epsilon", "must be finite and > 0"));
            }
            if p.n_min == 0 {
                return Err(invalid("pessimism.n_min", "must be at least 1"));
            }
            if !p.kappa.is_finite() {
                return Err(invalid("pessimism.kappa", "must be finite"));
            }
        }
        self.reward.validate()
    }
}
