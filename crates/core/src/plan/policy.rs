//! The planned policy: what the store keeps and what a fleet queries (§4.7).
use super::error::{PlanError, PolicyDecodeError, QueryError};
use super::frames::body_to_world_sin_cos;
use super::index::SupportIndex;
use super::kernel::{
    dispatch_dim, finish_derivatives, wrap_angle, ArdRbf, Geometry, ValueDerivatives, MAX_DIM,
};
use super::pessimism::{unknown_score, PairStatus};
use super::problem::{PlanProblem, PreparedProblem};
use super::query_sum::fused_query_sum;
use super::reward::CompiledReward;
use super::settings::{Evaluation, PlannerSettings, ValidPlannerSettings};
use super::transition::Chain;
use crate::estimate::neighbours::SpatialIndex;
use crate::estimate::{ActionSpec, LegacyMomentField, MomentField, PoseIndex, ShiftFrame};
use crate::points::QueryPoint;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::f64::consts::PI;

mod chain_query;

const MAGIC: &[u8; 8] = b"CNPOLICY";
/// Format 4 adds the failure probabilities (docs/design.md §3.6) as the body's last field.
/// Format 3 stores moment fields with overlap classes and standard errors (docs/design.md
/// §3.5). Format 2 (the chain evaluation, moment fields without them) and format 1
/// (collocation only, before the chain) are still read; format 1 is served as a collocation
/// policy.
const FORMAT_VERSION: u16 = 4;
const FORMAT_V3: u16 = 3;
const FORMAT_V2: u16 = 2;
const FORMAT_V1: u16 = 1;

/// The answer to `action(state, feature)` (§4.7).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActionAnswer {
    /// Index of the argmax action.
    pub action: usize,
    /// v(s) = Σ_j α_j k(s, s_j) (truncated kernel sum).
    pub value: f64,
    /// Per action `Q(s,a) = R(s,a) + γ(v(s) + μ_aᵀ∇v + ½ tr(σ_a ∇²v))`, or `R + γV_halt` for an
    /// unknown pair; NaN for an action that is unavailable here (undefined moments, no pessimism).
    pub q_values: Vec<f64>,
    /// s is farther than `out_of_support_radius` lengthscales from every supporting state, or
    /// the chosen action is unknown under pessimism.
    pub out_of_support: bool,
}

/// Everything that is stored; the rest of [`Policy`] is rebuilt from it deterministically.
/// `M` is the stored moment field: [`LegacyMomentField`] in format 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PolicyBody<M = MomentField> {
    state_names: Vec<String>,
    angle: Vec<bool>,
    pose: Option<PoseIndex>,
    feature_names: Vec<String>,
    actions: Vec<ActionSpec>,
    action_params: Vec<String>,
    /// JSON, because the settings use internally tagged enums that postcard cannot read back.
    settings_json: String,
    lengthscales: Vec<f64>,
    feature_scales: Vec<f64>,
    support: Vec<f64>,
    support_feature: Vec<f64>,
    moments: M,
    status: Vec<PairStatus>,
    reward_at_support: Vec<f64>,
    actions_at_support: Vec<usize>,
    evaluation: EvaluationBody,
    /// Last, so that a body of formats 2 and 3 reads as this one with `None` appended.
    failure: Option<StoredFailure>,
}

/// The failure column of a chain policy (docs/design.md §4.8): the probability that one control
/// step of each pair fails, N × A (0 where the pair is not known), and the column's value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StoredFailure {
    probability: Vec<f64>,
    value: f64,
}

impl PolicyBody<LegacyMomentField> {
    /// The same policy in the current format; its moments gain overlap classes and no
    /// standard errors.
    fn upgrade(self) -> PolicyBody {
        PolicyBody {
            state_names: self.state_names,
            angle: self.angle,
            pose: self.pose,
            feature_names: self.feature_names,
            actions: self.actions,
            action_params: self.action_params,
            settings_json: self.settings_json,
            lengthscales: self.lengthscales,
            feature_scales: self.feature_scales,
            support: self.support,
            support_feature: self.support_feature,
            moments: self.moments.into(),
            status: self.status,
            reward_at_support: self.reward_at_support,
            actions_at_support: self.actions_at_support,
            evaluation: self.evaluation,
            failure: self.failure,
        }
    }
}

/// What each evaluation needs at query time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum EvaluationBody {
    /// The kernel weights α of `v = Σ α_j k(·, s_j)` (§4.3).
    Collocation { alpha: Vec<f64> },
    /// The chain's values at the supporting states and what its transitions read (§4.8).
    Chain {
        values: Vec<f64>,
        terminal: Vec<Option<f64>>,
        spacing: Vec<f64>,
        out_value: f64,
    },
}

/// The format-1 body (collocation only), kept to read policies stored before the chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PolicyBodyV1 {
    state_names: Vec<String>,
    angle: Vec<bool>,
    pose: Option<PoseIndex>,
    feature_names: Vec<String>,
    actions: Vec<ActionSpec>,
    action_params: Vec<String>,
    settings_json: String,
    lengthscales: Vec<f64>,
    feature_scales: Vec<f64>,
    support: Vec<f64>,
    support_feature: Vec<f64>,
    alpha: Vec<f64>,
    moments: LegacyMomentField,
    status: Vec<PairStatus>,
    reward_at_support: Vec<f64>,
    actions_at_support: Vec<usize>,
}

impl PolicyBodyV1 {
    /// The same policy in format 2; its settings say `evaluation: collocation`.
    fn upgrade(self) -> Result<PolicyBody<LegacyMomentField>, String> {
        let mut settings: PlannerSettings =
            serde_json::from_str(&self.settings_json).map_err(|e| e.to_string())?;
        settings.evaluation = Evaluation::Collocation;
        Ok(PolicyBody {
            state_names: self.state_names,
            angle: self.angle,
            pose: self.pose,
            feature_names: self.feature_names,
            actions: self.actions,
            action_params: self.action_params,
            settings_json: serde_json::to_string(&settings).map_err(|e| e.to_string())?,
            lengthscales: self.lengthscales,
            feature_scales: self.feature_scales,
            support: self.support,
            support_feature: self.support_feature,
            moments: self.moments,
            status: self.status,
            reward_at_support: self.reward_at_support,
            actions_at_support: self.actions_at_support,
            evaluation: EvaluationBody::Collocation { alpha: self.alpha },
            failure: None,
        })
    }
}

/// The collocation query's kernel, index and sorted copies (§4.7).
#[derive(Debug, Clone)]
struct CollocationEngine {
    kernel: ArdRbf,
    period: Vec<f64>,
    /// Scaled coordinates in index order, structure-of-arrays `d × N`.
    z_sorted: Vec<f64>,
    alpha_sorted: Vec<f64>,
    /// Scaled features in index order, `dc × N`.
    c_sorted: Vec<f64>,
    index: SupportIndex,
}

/// The chain query's transitions and its u-space neighbour index (§4.8).
#[derive(Debug)]
pub(crate) struct ChainEngine {
    pub chain: Chain,
    /// Supporting states in u-space: state / spacing (angles periodic), feature / feature scale.
    pub index: SpatialIndex,
}

#[derive(Debug)]
enum Engine {
    Collocation(Box<CollocationEngine>),
    Chain(Box<ChainEngine>),
}

/// A planned policy: supporting states, the evaluation's values, the cached moment field,
/// actions and settings (§4.7, §4.8).
#[derive(Debug)]
pub struct Policy {
    body: PolicyBody,
    settings: PlannerSettings,
    reward: CompiledReward,
    params: Vec<Vec<f64>>,
    halt: Option<(f64, f64)>,
    engine: Engine,
}

#[derive(Default)]
struct QueryScratch {
    chain: chain_query::ChainQueryScratch,
    ranges: Vec<(usize, usize)>,
    q: Vec<f64>,
    nearest: Vec<(f64, usize)>,
    rewards: Vec<f64>,
    weights: Vec<(f64, usize)>,
}

thread_local! {
    static SCRATCH: RefCell<QueryScratch> = RefCell::new(QueryScratch::default());
}

/// A format-2 or -3 body with the failure field of format 4 appended as `None`.
fn with_no_failure(body: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(body.len() + 1);
    v.extend_from_slice(body);
    v.push(0);
    v
}

fn feature_scales(
    settings: &PlannerSettings,
    support_feature: &[f64],
    dc: usize,
) -> Result<Vec<f64>, PlanError> {
    if let Some(s) = &settings.feature_scales {
        if s.len() != dc {
            return Err(PlanError::ShapeMismatch {
                field: "feature_scales",
                expected: dc,
                got: s.len(),
            });
        }
        return Ok(s.clone());
    }
    let n = support_feature.len().checked_div(dc).unwrap_or(0);
    Ok((0..dc)
        .map(|k| {
            let mean = support_feature.iter().skip(k).step_by(dc).sum::<f64>() / n.max(1) as f64;
            let var = support_feature
                .iter()
                .skip(k)
                .step_by(dc)
                .map(|v| (v - mean).powi(2))
                .sum::<f64>()
                / n.max(1) as f64;
            // A constant feature has no spread to scale by; 1 keeps distances finite.
            if var > 0.0 {
                var.sqrt()
            } else {
                1.0
            }
        })
        .collect())
}

/// A state's u-space coordinates: each dimension over its spacing, angles wrapped first.
pub(crate) fn uspace_state<'a>(
    row: &'a [f64],
    angle: &'a [bool],
    spacing: &'a [f64],
) -> impl Iterator<Item = f64> + 'a {
    row.iter()
        .zip(angle)
        .zip(spacing)
        .map(|((&x, &is_angle), h)| if is_angle { wrap_angle(x) / h } else { x / h })
}

impl Policy {
    /// The stored body of a finished plan, with the evaluation's own part.
    fn body_for(
        problem: &PlanProblem,
        settings: &PlannerSettings,
        prep: &PreparedProblem,
        actions_at_support: Vec<usize>,
        evaluation: EvaluationBody,
    ) -> Result<PolicyBody, PlanError> {
        Ok(PolicyBody {
            state_names: problem.state_names.clone(),
            angle: problem.angle.clone(),
            pose: problem.pose,
            feature_names: problem.feature_names.clone(),
            actions: problem.actions.clone(),
            action_params: problem.action_params.clone(),
            settings_json: serde_json::to_string(settings)
                .map_err(|e| PlanError::PolicyBuild(e.to_string()))?,
            lengthscales: prep.kernel.lengthscales().to_vec(),
            feature_scales: feature_scales(settings, &problem.support_feature, prep.dc)?,
            support: problem.support.clone(),
            support_feature: problem.support_feature.clone(),
            moments: problem.moments.clone(),
            status: prep.status.clone(),
            reward_at_support: prep.reward.clone(),
            actions_at_support,
            evaluation,
            failure: None,
        })
    }

    /// The policy of a finished collocation plan (§4.3).
    pub(crate) fn from_collocation(
        problem: &PlanProblem,
        settings: &ValidPlannerSettings,
        prep: &PreparedProblem,
        alpha: &[f64],
        actions_at_support: Vec<usize>,
    ) -> Result<Self, PlanError> {
        let body = Self::body_for(
            problem,
            settings,
            prep,
            actions_at_support,
            EvaluationBody::Collocation {
                alpha: alpha.to_vec(),
            },
        )?;
        Self::rebuild(body).map_err(PlanError::PolicyBuild)
    }

    /// The policy of a finished chain plan (§4.8).
    pub(crate) fn from_chain(
        problem: &PlanProblem,
        settings: &ValidPlannerSettings,
        prep: &PreparedProblem,
        chain: &Chain,
        values: Vec<f64>,
        actions_at_support: Vec<usize>,
    ) -> Result<Self, PlanError> {
        let mut body = Self::body_for(
            problem,
            settings,
            prep,
            actions_at_support,
            EvaluationBody::Chain {
                values,
                terminal: prep.terminal.clone(),
                spacing: chain.spacing.clone(),
                out_value: chain.out_value,
            },
        )?;
        body.failure = prep.failure.as_ref().map(|p| StoredFailure {
            probability: p.clone(),
            value: chain.failure_value,
        });
        Self::rebuild(body).map_err(PlanError::PolicyBuild)
    }

    fn rebuild(body: PolicyBody) -> Result<Self, String> {
        let settings: PlannerSettings =
            serde_json::from_str(&body.settings_json).map_err(|e| e.to_string())?;
        let valid = settings.validate().map_err(|e| e.to_string())?;
        let d = body.angle.len();
        let dc = body.feature_names.len();
        let a = body.actions.len();
        if d == 0 || d > MAX_DIM || body.state_names.len() != d {
            return Err(format!(
                "state dimension {d} is unsupported or inconsistent"
            ));
        }
        let n = body.support.len() / d;
        let evaluation_ok = match &body.evaluation {
            EvaluationBody::Collocation { alpha } => alpha.len() == n,
            EvaluationBody::Chain {
                values,
                terminal,
                spacing,
                out_value,
            } => {
                values.len() == n
                    && terminal.len() == n
                    && spacing.len() == d
                    && out_value.is_finite()
                    && values.iter().all(|v| v.is_finite())
            }
        };
        let failure_ok = match (&body.failure, &body.evaluation) {
            (None, _) => true,
            (Some(f), EvaluationBody::Chain { .. }) => {
                f.probability.len() == n * a
                    && f.probability.iter().all(|p| (0.0..=1.0).contains(p))
                    && f.value.is_finite()
            }
            (Some(_), EvaluationBody::Collocation { .. }) => false,
        };
        let ok = n > 0
            && evaluation_ok
            && failure_ok
            && body.support.len() == n * d
            && body.support_feature.len() == n * dc
            && body.lengthscales.len() == d
            && body.feature_scales.len() == dc
            && body.moments.points == n
            && body.moments.actions == a
            && body.moments.dim == d
            && body.moments.mu.len() == n * a * d
            && body.moments.sigma.len() == n * a * d * d
            && body.moments.mu_se.len() == n * a * d
            && body.moments.diagnostics.len() == n * a
            && body.status.len() == n * a
            && body.reward_at_support.len() == n * a
            && body.actions_at_support.len() == n
            && body.actions_at_support.iter().all(|&x| x < a)
            && body
                .actions
                .iter()
                .all(|x| x.params.len() == body.action_params.len())
            && (body.moments.frame == ShiftFrame::World || body.pose.is_some());
        if !ok {
            return Err("array shapes disagree".into());
        }
        // The pose indexes the state on every body-frame query; the fuzzer found a stored pose
        // pointing past the state, which panicked there instead of failing here.
        if let Some(pose) = body.pose {
            let (x, y, h) = (pose.x, pose.y, pose.heading);
            if x.max(y).max(h) >= d || x == y || x == h || y == h || !body.angle[h] {
                return Err(format!(
                    "pose (x {x}, y {y}, heading {h}) does not name distinct state dimensions with an angle heading (state dimension {d})"
                ));
            }
        }
        // The planner writes only finite supporting states and features; a stored policy with
        // others is corrupt (docs/design.md §4.11).
        if let Some(i) = body.support.iter().position(|v| !v.is_finite()) {
            return Err(format!("supporting state {} is not finite", i / d));
        }
        if let Some(i) = body.support_feature.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "the feature of supporting state {} is not finite",
                i / dc
            ));
        }
        let reward = CompiledReward::compile(
            &settings.reward,
            &body.state_names,
            &body.feature_names,
            &body.action_params,
            &body.angle,
        )
        .map_err(|e| e.to_string())?;
        let params: Vec<Vec<f64>> = body.actions.iter().map(|x| x.params.clone()).collect();
        let halt = settings
            .pessimism
            .as_ref()
            .map(|p| (p.kappa, p.v_halt(settings.gamma)));
        let engine = match &body.evaluation {
            EvaluationBody::Collocation { alpha } => {
                Engine::Collocation(Box::new(Self::collocation_engine(&body, alpha, &settings)?))
            }
            EvaluationBody::Chain {
                spacing, out_value, ..
            } => Engine::Chain(Box::new(Self::chain_engine(
                &body,
                &valid,
                spacing,
                *out_value,
                body.failure.as_ref().map_or(*out_value, |f| f.value),
                reward.clone(),
                params.clone(),
            )?)),
        };
        Ok(Self {
            body,
            settings,
            reward,
            params,
            halt,
            engine,
        })
    }

    fn collocation_engine(
        body: &PolicyBody,
        alpha: &[f64],
        settings: &PlannerSettings,
    ) -> Result<CollocationEngine, String> {
        let d = body.angle.len();
        let dc = body.feature_names.len();
        let n = alpha.len();
        let kernel = ArdRbf::new(&body.lengthscales, &body.angle).map_err(|e| e.to_string())?;
        let period: Vec<f64> = (0..d)
            .map(|k| {
                if body.angle[k] {
                    2.0 * PI / body.lengthscales[k]
                } else {
                    0.0
                }
            })
            .collect();
        let mut z = vec![0.0; d * n];
        for (j, row) in body.support.chunks_exact(d).enumerate() {
            for k in 0..d {
                let s = if body.angle[k] {
                    wrap_angle(row[k])
                } else {
                    row[k]
                };
                z[k * n + j] = s / body.lengthscales[k];
            }
        }
        // Finite states can still overflow when divided by a tiny lengthscale.
        if let Some(i) = z.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "supporting state {} overflows when divided by its lengthscales",
                i % n
            ));
        }
        let index = SupportIndex::new(&z, n, d, &period, settings.truncation);
        let mut z_sorted = vec![0.0; d * n];
        let mut c_sorted = vec![0.0; dc * n];
        let mut alpha_sorted = vec![0.0; n];
        for (t, &j) in index.order.iter().enumerate() {
            for k in 0..d {
                z_sorted[k * n + t] = z[k * n + j];
            }
            for k in 0..dc {
                c_sorted[k * n + t] = body.support_feature[j * dc + k] / body.feature_scales[k];
            }
            alpha_sorted[t] = alpha[j];
        }
        Ok(CollocationEngine {
            kernel,
            period,
            z_sorted,
            alpha_sorted,
            c_sorted,
            index,
        })
    }

    fn chain_engine(
        body: &PolicyBody,
        settings: &ValidPlannerSettings,
        spacing: &[f64],
        out_value: f64,
        failure_value: f64,
        reward: CompiledReward,
        params: Vec<Vec<f64>>,
    ) -> Result<ChainEngine, String> {
        let d = body.angle.len();
        let dc = body.feature_names.len();
        let (locator, spacing) =
            super::locate::SupportLocator::new(&body.support, d, &body.angle, Some(spacing))?;
        let mut coords = Vec::with_capacity(body.support.len() + body.support_feature.len());
        for (i, row) in body.support.chunks_exact(d).enumerate() {
            coords.extend(uspace_state(row, &body.angle, &spacing));
            let feat = &body.support_feature[i * dc..(i + 1) * dc];
            coords.extend(feat.iter().zip(&body.feature_scales).map(|(c, s)| c / s));
        }
        let period: Vec<f64> = (0..d + dc)
            .map(|k| {
                if k < d && body.angle[k] {
                    2.0 * PI / spacing[k]
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let index = SpatialIndex::build(coords, d + dc, period).map_err(|e| e.to_string())?;
        let chain = Chain {
            d,
            dc,
            a: body.actions.len(),
            angle: body.angle.clone(),
            pose: body.pose,
            frame: body.moments.frame,
            gamma: settings.gamma,
            max_hold: settings.chain.max_hold,
            spacing,
            locator,
            reward,
            params,
            out_value,
            failure_value,
            clamp: super::transition::clamp_bounds(&body.support, d, &settings.chain.clamp),
        };
        Ok(ChainEngine { chain, index })
    }

    /// Serialise losslessly (f64 bit-exact): magic, format version, postcard body.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(16 + 8 * self.len() * (2 + self.body.actions.len()));
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        // Infallible: the body holds only sized sequences, strings, numbers and plain enums,
        // all of which postcard encodes into a growable Vec.
        let body = postcard::to_allocvec(&self.body).expect("postcard encodes PolicyBody");
        out.extend_from_slice(&body);
        out
    }

    /// Decode bytes written by [`Policy::to_bytes`], checking magic, version and consistency.
    pub fn from_bytes(b: &[u8]) -> Result<Policy, PolicyDecodeError> {
        if b.len() < MAGIC.len() + 2 || &b[..MAGIC.len()] != MAGIC {
            return Err(PolicyDecodeError::BadMagic);
        }
        let version = u16::from_le_bytes([b[MAGIC.len()], b[MAGIC.len() + 1]]);
        let rest = &b[MAGIC.len() + 2..];
        let body_error = |e: postcard::Error| PolicyDecodeError::Body(e.to_string());
        let body: PolicyBody = match version {
            FORMAT_VERSION => postcard::from_bytes(rest).map_err(body_error)?,
            // Formats 2 and 3 end before the failure field; postcard writes `None` as one 0.
            FORMAT_V3 => postcard::from_bytes(&with_no_failure(rest)).map_err(body_error)?,
            FORMAT_V2 => {
                postcard::from_bytes::<PolicyBody<LegacyMomentField>>(&with_no_failure(rest))
                    .map_err(body_error)?
                    .upgrade()
            }
            FORMAT_V1 => postcard::from_bytes::<PolicyBodyV1>(rest)
                .map_err(body_error)?
                .upgrade()
                .map_err(PolicyDecodeError::Invalid)?
                .upgrade(),
            other => return Err(PolicyDecodeError::UnsupportedVersion(other)),
        };
        Self::rebuild(body).map_err(PolicyDecodeError::Invalid)
    }

    /// The planner settings the policy was solved with.
    pub fn settings(&self) -> &PlannerSettings {
        &self.settings
    }

    /// The moment field at the supporting states, as the policy was solved on it.
    pub fn moments(&self) -> &MomentField {
        &self.body.moments
    }

    /// The features at the supporting states, `len() × feature dimension`.
    pub fn support_feature(&self) -> &[f64] {
        &self.body.support_feature
    }

    /// The action set.
    pub fn actions(&self) -> &[ActionSpec] {
        &self.body.actions
    }

    /// Supporting states, row-major N × d.
    pub fn support(&self) -> &[f64] {
        &self.body.support
    }

    /// Number of supporting states.
    pub fn len(&self) -> usize {
        self.body.actions_at_support.len()
    }

    /// Whether there are no supporting states (never true for a built policy).
    pub fn is_empty(&self) -> bool {
        self.body.actions_at_support.is_empty()
    }

    /// The evaluation the policy was planned with.
    pub fn evaluation(&self) -> Evaluation {
        match self.body.evaluation {
            EvaluationBody::Collocation { .. } => Evaluation::Collocation,
            EvaluationBody::Chain { .. } => Evaluation::Chain,
        }
    }

    /// Collocation: the kernel weights α of `v = Σ α_j k(·, s_j)`; `None` for a chain policy.
    pub fn alpha(&self) -> Option<&[f64]> {
        match &self.body.evaluation {
            EvaluationBody::Collocation { alpha } => Some(alpha),
            EvaluationBody::Chain { .. } => None,
        }
    }

    /// Chain: the value of the absorbing out column; `None` for a collocation policy.
    pub fn out_value(&self) -> Option<f64> {
        match &self.body.evaluation {
            EvaluationBody::Chain { out_value, .. } => Some(*out_value),
            EvaluationBody::Collocation { .. } => None,
        }
    }

    /// The failure column's value, when the plan modelled failures (docs/design.md §4.8).
    pub fn failure_value(&self) -> Option<f64> {
        self.body.failure.as_ref().map(|f| f.value)
    }

    /// The probability that one control step of `action` fails at supporting state `point`
    /// (0 where the pair is not known); `None` when the plan modelled no failures.
    pub fn failure_probability(&self, point: usize, action: usize) -> Option<f64> {
        let a = self.body.actions.len();
        let f = self.body.failure.as_ref()?;
        (action < a).then(|| f.probability.get(point * a + action).copied())?
    }

    /// The lengthscales used.
    pub fn lengthscales(&self) -> &[f64] {
        &self.body.lengthscales
    }

    /// π(s_i) at every supporting state: the greedy action under the final v (§4.4).
    pub fn actions_at_support(&self) -> &[usize] {
        &self.body.actions_at_support
    }

    /// The status of every (supporting state, action) pair, N × A.
    pub fn pair_status(&self) -> &[PairStatus] {
        &self.body.status
    }

    /// V at the supporting states: the chain's solution (§4.8), or `(λI + K) α` for
    /// collocation, the quantity its linear system pins (§4.3).
    pub fn supporting_values(&self) -> Vec<f64> {
        let (alpha, col) = match (&self.body.evaluation, &self.engine) {
            (EvaluationBody::Chain { values, .. }, _) => return values.clone(),
            (EvaluationBody::Collocation { alpha }, Engine::Collocation(c)) => (alpha, c),
            (EvaluationBody::Collocation { .. }, Engine::Chain(_)) => return Vec::new(),
        };
        let d = self.body.angle.len();
        let s = &self.body.support;
        let lambda = self.settings.lambda;
        (0..self.len())
            .into_par_iter()
            .map(|i| {
                let xi = &s[i * d..(i + 1) * d];
                let kv: f64 = (0..self.len())
                    .map(|j| alpha[j] * col.kernel.value(xi, &s[j * d..(j + 1) * d]))
                    .sum();
                kv + lambda * alpha[i]
            })
            .collect()
    }

    /// Answer many queries in parallel: `states` N_q × d, `features` N_q × dc.
    pub fn actions_batch(
        &self,
        states: &[f64],
        features: &[f64],
    ) -> Vec<Result<ActionAnswer, QueryError>> {
        let d = self.body.angle.len();
        let dc = self.body.feature_names.len();
        let nq = states.len() / d;
        (0..nq)
            .into_par_iter()
            .map(|i| {
                let f = if dc == 0 {
                    &features[0..0]
                } else {
                    features.get(i * dc..(i + 1) * dc).unwrap_or(&[])
                };
                self.action(&states[i * d..(i + 1) * d], f)
            })
            .collect()
    }

    /// The action at (state, feature), with value, Q values and the out-of-support flag (§4.7).
    pub fn action(&self, state: &[f64], feature: &[f64]) -> Result<ActionAnswer, QueryError> {
        let point = QueryPoint::new(
            state,
            feature,
            self.body.angle.len(),
            self.body.feature_names.len(),
        )?;
        let (state, feature) = (point.state(), point.feature());
        let d = state.len();
        let answer = SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            match &self.engine {
                Engine::Collocation(col) => {
                    dispatch_dim!(d, query(self, col, state, feature, &mut scratch))
                }
                Engine::Chain(engine) => {
                    chain_query::query(self, engine, state, feature, &mut scratch.chain)
                }
            }
        })?;
        // Undefined actions carry NaN in `q_values` by contract; the chosen one never may.
        if !answer.value.is_finite() {
            return Err(QueryError::NonFiniteAnswer { what: "value" });
        }
        if !answer
            .q_values
            .get(answer.action)
            .is_some_and(|q| q.is_finite())
        {
            return Err(QueryError::NonFiniteAnswer { what: "q_value" });
        }
        Ok(answer)
    }
}

/// The generator score `R + γ(μᵀ∇v + ½ tr(σ∇²v))` of a known pair (§4.4, §4.7).
pub(crate) fn generator_score(
    reward: f64,
    mu: &[f64],
    sigma: &[f64],
    der: &ValueDerivatives,
    d: usize,
    gamma: f64,
) -> f64 {
    let mut lin = 0.0;
    let mut tr = 0.0;
    for r in 0..d {
        lin += mu[r] * der.grad[r];
        for c in 0..d {
            tr += sigma[r * d + c] * der.hess[c * d + r];
        }
    }
    reward + gamma * (lin + 0.5 * tr)
}

fn query<const D: usize>(
    p: &Policy,
    col: &CollocationEngine,
    state: &[f64],
    feature: &[f64],
    s: &mut QueryScratch,
) -> Result<ActionAnswer, QueryError> {
    let n = p.len();
    let dc = p.body.feature_names.len();
    let a = p.body.actions.len();
    let gamma = p.settings.gamma;
    let geo = Geometry::<D>::new(&col.period, &p.body.lengthscales);
    let mut zq = [0.0; D];
    for k in 0..D {
        let v = if p.body.angle[k] {
            wrap_angle(state[k])
        } else {
            state[k]
        };
        zq[k] = v / p.body.lengthscales[k];
    }
    col.index.candidate_ranges(&zq, &mut s.ranges);
    let total: usize = s.ranges.iter().map(|(a, b)| b - a).sum();
    if s.q.len() < total {
        s.q.resize(total, 0.0);
    }
    let mut acc = ValueDerivatives::ZERO;
    let mut off = 0;
    let r2 = p.settings.truncation * p.settings.truncation;
    for &(st, en) in &s.ranges {
        let m = en - st;
        let cols: [&[f64]; D] = std::array::from_fn(|k| &col.z_sorted[k * n + st..k * n + en]);
        fused_query_sum::<D>(
            &zq,
            cols,
            &col.alpha_sorted[st..en],
            &geo,
            r2,
            &mut s.q[off..off + m],
            &mut acc,
        );
        off += m;
    }
    finish_derivatives::<D>(&mut acc, col.kernel.inv_l2());

    // k nearest supporting states in scaled u-space (state distance + scaled feature distance).
    let kn = p.settings.interpolation_neighbours.min(n);
    s.nearest.clear();
    // Keeps `nearest` sorted by distance with at most kn entries.
    let push = |nearest: &mut Vec<(f64, usize)>, qu: f64, j: usize| {
        if nearest.len() == kn {
            if qu >= nearest[kn - 1].0 {
                return;
            }
            nearest.pop();
        }
        let at = nearest.partition_point(|x| x.0 <= qu);
        nearest.insert(at, (qu, j));
    };
    if dc > 0 {
        // The feature distance joins the state distance in a separate pass, so the
        // state-only case below stays a plain compare-and-skip scan.
        for k in 0..dc {
            let fq = feature[k] / p.body.feature_scales[k];
            let col = &col.c_sorted[k * n..(k + 1) * n];
            let mut off = 0;
            for &(st, en) in &s.ranges {
                for (q, &c) in s.q[off..off + en - st].iter_mut().zip(&col[st..en]) {
                    let dlt = fq - c;
                    *q += dlt * dlt;
                }
                off += en - st;
            }
        }
    }
    let mut qmin = f64::INFINITY;
    // The kn-th smallest distance so far, once there are kn: a register compare per candidate.
    // Blocks whose minimum cannot enter are skipped by a branch-free (vectorisable) minimum.
    const BLOCK: usize = 16;
    let mut admit = f64::INFINITY;
    let mut off = 0;
    for &(st, en) in &s.ranges {
        let qs = &s.q[off..off + en - st];
        off += en - st;
        for (b, block) in qs.chunks(BLOCK).enumerate() {
            let least = block
                .iter()
                .fold(f64::INFINITY, |m, &x| if x < m { x } else { m });
            if least >= admit {
                continue;
            }
            for (t, &qu) in block.iter().enumerate() {
                if qu < admit {
                    push(&mut s.nearest, qu, st + b * BLOCK + t);
                    if s.nearest.len() == kn {
                        admit = s.nearest[kn - 1].0;
                    }
                }
            }
        }
    }
    // The state-space distance of the nearest candidate decides out-of-support; with features
    // the stored distances include them, so recompute the state part for the nearest only.
    let state_q = |slot: usize| -> f64 {
        let mut q = 0.0;
        for k in 0..D {
            let mut dl = zq[k] - col.z_sorted[k * n + slot];
            dl -= geo.period[k] * (dl * geo.inv_period[k]).round();
            q += dl * dl;
        }
        q
    };
    if dc == 0 {
        qmin = s.nearest.first().map_or(f64::INFINITY, |x| x.0);
    } else {
        for &(_, slot) in &s.nearest {
            qmin = qmin.min(state_q(slot));
        }
    }
    let feat_dist = |slot: usize| -> f64 {
        let mut f = 0.0;
        for k in 0..dc {
            let dlt = feature[k] / p.body.feature_scales[k] - col.c_sorted[k * n + slot];
            f += dlt * dlt;
        }
        f
    };
    if s.nearest.is_empty() {
        // Far from every supporting state: find the nearest ones by a full scan (rare path).
        for slot in 0..n {
            let q = state_q(slot);
            qmin = qmin.min(q);
            push(&mut s.nearest, q + feat_dist(slot), slot);
        }
    }
    let oos_r2 = p.settings.out_of_support_radius * p.settings.out_of_support_radius;
    let mut out_of_support = qmin > oos_r2;

    // Rewards at the query point.
    s.rewards.clear();
    s.rewards.resize(a, f64::NAN);
    let rewards = &mut s.rewards;
    let exact = s.nearest[0].0 < 1e-24;
    s.weights.clear();
    if exact {
        s.weights.push((1.0, col.index.order[s.nearest[0].1]));
    } else {
        // Inverse-squared-distance weights reproduce the cached values exactly at the nodes.
        s.weights.extend(
            s.nearest
                .iter()
                .map(|&(qu, slot)| (1.0 / qu, col.index.order[slot])),
        );
    }
    let weights = &s.weights;
    match &p.reward {
        CompiledReward::Logged => {
            for (act, r) in rewards.iter_mut().enumerate() {
                let (mut sw, mut sr) = (0.0, 0.0);
                for &(w, j) in weights {
                    let v = p.body.reward_at_support[j * a + act];
                    if v.is_finite() {
                        sw += w;
                        sr += w * v;
                    }
                }
                if sw > 0.0 {
                    *r = sr / sw;
                }
            }
        }
        cr => cr
            .evaluate(state, feature, &p.params, rewards)
            .map_err(|(action, reason)| QueryError::Reward { action, reason })?,
    }

    let nearest_j = weights[0].1;
    let mut q_values = vec![f64::NAN; a];
    // Known actions dominate unknown ones, as in planning (see `pessimism` module docs).
    let mut best: [Option<(usize, f64)>; 2] = [None, None];
    let mut mu = [0.0; MAX_DIM];
    let mut sigma = [0.0; MAX_DIM * MAX_DIM];
    let mf = &p.body.moments;
    let rotation = match (mf.frame, p.body.pose) {
        (ShiftFrame::Body, Some(pose)) => Some((pose, state[pose.heading].sin_cos())),
        _ => None,
    };
    for act in 0..a {
        let status = p.body.status[nearest_j * a + act];
        let q = match status {
            PairStatus::Unavailable => continue,
            PairStatus::Unknown => {
                let (kappa, v_halt) = p.halt.unwrap_or((0.0, 0.0));
                unknown_score(rewards[act], kappa, gamma, v_halt, acc.v)
            }
            PairStatus::Known => {
                let mut sw = 0.0;
                mu[..D].fill(0.0);
                sigma[..D * D].fill(0.0);
                for &(w, j) in weights {
                    if p.body.status[j * a + act] != PairStatus::Known {
                        continue;
                    }
                    sw += w;
                    for (m, v) in mu[..D].iter_mut().zip(mf.mu(j, act)) {
                        *m += w * v;
                    }
                    for (m, v) in sigma[..D * D].iter_mut().zip(mf.sigma(j, act)) {
                        *m += w * v;
                    }
                }
                for m in mu[..D].iter_mut().chain(sigma[..D * D].iter_mut()) {
                    *m /= sw;
                }
                if let Some((pose, sin_cos)) = rotation {
                    body_to_world_sin_cos(&mut mu[..D], &mut sigma[..D * D], D, pose, sin_cos);
                }
                if !rewards[act].is_finite() {
                    continue;
                }
                generator_score(rewards[act], &mu[..D], &sigma[..D * D], &acc, D, gamma)
            }
        };
        q_values[act] = q + gamma * acc.v;
        let slot = usize::from(status == PairStatus::Unknown);
        if best[slot].is_none_or(|(_, bq)| q > bq) {
            best[slot] = Some((act, q));
        }
    }
    let (action, _) = best[0].or(best[1]).ok_or(QueryError::NoAvailableAction)?;
    if p.body.status[nearest_j * a + action] == PairStatus::Unknown {
        out_of_support = true;
    }
    Ok(ActionAnswer {
        action,
        value: acc.v,
        q_values,
        out_of_support,
    })
}
