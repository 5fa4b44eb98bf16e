//! The planning problem the caller builds, and its validated, solver-ready form.
use super::error::PlanError;
use super::frames::body_to_world;
use super::kernel::{wrap_angle, ArdRbf, MAX_DIM};
use super::pessimism::{classify, PairStatus};
use super::reward::CompiledReward;
use super::settings::ValidPlannerSettings;
use super::support::derive_lengthscales;
use crate::estimate::{ActionSpec, MomentField, PoseIndex, ShiftFrame};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Everything the solver needs, built by the caller (glue: `pipeline::learn_and_plan`).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanProblem {
    /// State dimension names (expression variables).
    pub state_names: Vec<String>,
    /// Per state dimension: is it an angle?
    pub angle: Vec<bool>,
    /// Pose indices; required when `moments.frame` is body.
    pub pose: Option<PoseIndex>,
    /// Feature dimension names (expression variables).
    pub feature_names: Vec<String>,
    /// The action set.
    pub actions: Vec<ActionSpec>,
    /// Action parameter names (expression variables).
    pub action_params: Vec<String>,
    /// Supporting states, row-major N × ds.
    pub support: Vec<f64>,
    /// Feature at each supporting state, row-major N × dc.
    pub support_feature: Vec<f64>,
    /// Moments at the N supporting states, body or world frame.
    pub moments: MomentField,
    /// Logged reward N × A for `RewardSpec::Logged` (NaN = undefined).
    pub logged_reward: Option<Vec<f64>>,
    /// Per supporting state: `Some(v)` pins V_i = v with a Dirichlet row (crash, off-track, goal).
    pub terminal: Vec<Option<f64>>,
    /// Probability that one control step of the pair fails (docs/design.md §3.6), N × A, in
    /// [0, 1] (NaN = undefined); `None` when the data marks no failure.
    pub failure: Option<Vec<f64>>,
    /// Optional starting policy (e.g. the behaviour action most frequent nearby, §4.4);
    /// `None` = greedy under v = 0. Unusable entries fall back to the greedy choice.
    pub initial_policy: Option<Vec<usize>>,
}

/// The validated problem: scaled coordinates, world-frame moments, rewards and pair status.
#[derive(Debug, Clone)]
pub struct PreparedProblem {
    /// N.
    pub n: usize,
    /// State dimension.
    pub d: usize,
    /// Feature dimension.
    pub dc: usize,
    /// Number of actions.
    pub a: usize,
    /// The kernel.
    pub kernel: ArdRbf,
    /// Scaled coordinates `z = s/l` (angles wrapped first), structure-of-arrays `d × N`.
    pub z: Vec<f64>,
    /// Period of each scaled dimension (`2π/l` on angles, 0 on linear dims).
    pub period: Vec<f64>,
    /// World-frame μ, N × A × d.
    pub mu_w: Vec<f64>,
    /// World-frame σ symmetrised, N × A × d × d.
    pub sigma_w: Vec<f64>,
    /// `Σ_d σ_dd / l_d²` per pair, N × A.
    pub trace_term: Vec<f64>,
    /// R(s_i, a), N × A (NaN where undefined).
    pub reward: Vec<f64>,
    /// Pair status, N × A.
    pub status: Vec<PairStatus>,
    /// Dirichlet value per state (caller terminal first, then goal arrival).
    pub terminal: Vec<Option<f64>>,
    /// γ.
    pub gamma: f64,
    /// λ.
    pub lambda: f64,
    /// `(κ, V_halt)` when pessimism is on.
    pub halt: Option<(f64, f64)>,
    /// The compiled reward.
    pub compiled_reward: CompiledReward,
    /// Failure probability per known pair, N × A (0 elsewhere); `None` when not modelled.
    pub failure: Option<Vec<f64>>,
    /// Squared truncation radius in scaled units.
    pub r2: f64,
}

fn check_len(field: &'static str, expected: usize, got: usize) -> Result<(), PlanError> {
    if expected != got {
        return Err(PlanError::ShapeMismatch {
            field,
            expected,
            got,
        });
    }
    Ok(())
}

fn check_finite(field: &'static str, v: &[f64]) -> Result<(), PlanError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(PlanError::NonFinite { field, index }),
        None => Ok(()),
    }
}

impl PreparedProblem {
    /// Validate `problem` against `settings` and precompute everything the loop reads.
    pub fn new(problem: &PlanProblem, settings: &ValidPlannerSettings) -> Result<Self, PlanError> {
        let d = problem.angle.len();
        if d == 0 || d > MAX_DIM {
            return Err(PlanError::UnsupportedDimension {
                max: MAX_DIM,
                got: d,
            });
        }
        check_len("state_names", d, problem.state_names.len())?;
        let dc = problem.feature_names.len();
        let a = problem.actions.len();
        if a == 0 {
            return Err(PlanError::ShapeMismatch {
                field: "actions",
                expected: 1,
                got: 0,
            });
        }
        for act in &problem.actions {
            check_len(
                "actions[].params",
                problem.action_params.len(),
                act.params.len(),
            )?;
        }
        if problem.support.is_empty() || !problem.support.len().is_multiple_of(d) {
            return Err(PlanError::ShapeMismatch {
                field: "support",
                expected: d * (problem.support.len() / d).max(1),
                got: problem.support.len(),
            });
        }
        let n = problem.support.len() / d;
        check_finite("support", &problem.support)?;
        check_len("support_feature", n * dc, problem.support_feature.len())?;
        check_finite("support_feature", &problem.support_feature)?;
        check_len("terminal", n, problem.terminal.len())?;
        let m = &problem.moments;
        check_len("moments.points", n, m.points)?;
        check_len("moments.actions", a, m.actions)?;
        check_len("moments.dim", d, m.dim)?;
        check_len("moments.mu", n * a * d, m.mu.len())?;
        check_len("moments.sigma", n * a * d * d, m.sigma.len())?;
        check_len("moments.diagnostics", n * a, m.diagnostics.len())?;
        if let Some(p) = &problem.initial_policy {
            check_len("initial_policy", n, p.len())?;
        }
        for (i, t) in problem.terminal.iter().enumerate() {
            if matches!(t, Some(v) if !v.is_finite()) {
                return Err(PlanError::NonFinite {
                    field: "terminal",
                    index: i,
                });
            }
        }
        let pose = match (m.frame, problem.pose) {
            (ShiftFrame::Body, None) => return Err(PlanError::BodyFrameWithoutPose),
            (ShiftFrame::Body, Some(p)) => Some(p),
            (ShiftFrame::World, _) => None,
        };
        if let Some(p) = pose {
            if p.x >= d || p.y >= d || p.heading >= d {
                return Err(PlanError::ShapeMismatch {
                    field: "pose",
                    expected: d,
                    got: p.x.max(p.y).max(p.heading) + 1,
                });
            }
        }

        let lengthscales = match &settings.lengthscales {
            Some(l) => {
                check_len("lengthscales", d, l.len())?;
                l.clone()
            }
            None => derive_lengthscales(&problem.support, d, &problem.angle)?,
        };
        let kernel = ArdRbf::new(&lengthscales, &problem.angle)?;
        let period: Vec<f64> = (0..d)
            .map(|k| {
                if problem.angle[k] {
                    2.0 * PI / lengthscales[k]
                } else {
                    0.0
                }
            })
            .collect();
        let mut z = vec![0.0; d * n];
        for (j, row) in problem.support.chunks_exact(d).enumerate() {
            for k in 0..d {
                let s = if problem.angle[k] {
                    wrap_angle(row[k])
                } else {
                    row[k]
                };
                z[k * n + j] = s / lengthscales[k];
            }
        }

        let compiled_reward = CompiledReward::compile(
            &settings.reward,
            &problem.state_names,
            &problem.feature_names,
            &problem.action_params,
            &problem.angle,
        )?;
        let params: Vec<Vec<f64>> = problem.actions.iter().map(|x| x.params.clone()).collect();
        let mut reward = vec![f64::NAN; n * a];
        match &compiled_reward {
            CompiledReward::Logged => {
                let lr = problem.logged_reward.as_ref().ok_or(PlanError::Reward(
                    "kind `logged` needs the logged reward field (the dataset has no `r`?)".into(),
                ))?;
                check_len("logged_reward", n * a, lr.len())?;
                if lr.iter().any(|v| v.is_infinite()) {
                    return Err(PlanError::NonFinite {
                        field: "logged_reward",
                        index: lr.iter().position(|v| v.is_infinite()).unwrap_or(0),
                    });
                }
                reward.copy_from_slice(lr);
            }
            cr => {
                reward
                    .par_chunks_mut(a)
                    .enumerate()
                    .try_for_each(|(i, out)| {
                        cr.evaluate(
                            &problem.support[i * d..(i + 1) * d],
                            &problem.support_feature[i * dc..(i + 1) * dc],
                            &params,
                            out,
                        )
                        .map_err(|(action, reason)| {
                            PlanError::RewardValue {
                                state: i,
                                action,
                                reason,
                            }
                        })
                    })?;
            }
        }

        let terminal: Vec<Option<f64>> = problem
            .terminal
            .iter()
            .enumerate()
            .map(|(i, t)| {
                t.or_else(|| compiled_reward.terminal_value(&problem.support[i * d..(i + 1) * d]))
            })
            .collect();

        let halt = settings
            .pessimism
            .as_ref()
            .map(|p| (p.kappa, p.v_halt(settings.gamma)));
        let inv_l2 = kernel.inv_l2().to_vec();
        let mut mu_w = m.mu.clone();
        let mut sigma_w = m.sigma.clone();
        let mut trace_term = vec![0.0; n * a];
        let mut status = vec![PairStatus::Unavailable; n * a];
        for i in 0..n {
            for act in 0..a {
                let p = i * a + act;
                let no_overlap = settings.no_overlap;
                status[p] = classify(m, i, act, reward[p], halt.is_some(), no_overlap);
                let mu = &mut mu_w[p * d..(p + 1) * d];
                let sg = &mut sigma_w[p * d * d..(p + 1) * d * d];
                if status[p] != PairStatus::Known {
                    // Unknown/unavailable pairs never enter B; zeros keep the buffers finite.
                    mu.fill(0.0);
                    sg.fill(0.0);
                    continue;
                }
                if let Some(pz) = pose {
                    body_to_world(mu, sg, d, pz, problem.support[i * d + pz.heading]);
                }
                for r in 0..d {
                    for c in r + 1..d {
                        let s = 0.5 * (sg[r * d + c] + sg[c * d + r]);
                        sg[r * d + c] = s;
                        sg[c * d + r] = s;
                    }
                }
                trace_term[p] = (0..d).map(|k| sg[k * d + k] * inv_l2[k]).sum();
            }
        }
        let failure = match &problem.failure {
            None => None,
            Some(f) => {
                check_len("failure", n * a, f.len())?;
                let mut out = vec![0.0; n * a];
                for (p, (o, &v)) in out.iter_mut().zip(f).enumerate() {
                    if status[p] != PairStatus::Known {
                        continue;
                    }
                    // A known pair's moments are defined, and its failure estimate comes from
                    // the same weights, so it is defined too; anything else is a caller's bug.
                    if !(0.0..=1.0).contains(&v) {
                        return Err(PlanError::FailureProbability { index: p, value: v });
                    }
                    *o = v;
                }
                Some(out)
            }
        };
        Ok(Self {
            n,
            d,
            dc,
            a,
            kernel,
            z,
            period,
            mu_w,
            sigma_w,
            trace_term,
            reward,
            status,
            terminal,
            gamma: settings.gamma,
            lambda: settings.lambda,
            halt,
            compiled_reward,
            failure,
            r2: settings.truncation * settings.truncation,
        })
    }
}
