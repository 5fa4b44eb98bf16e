//! The race-track experiment driver: environments, logging, planning with each estimator, trials
//! and metrics (paper §V "Proof-of-Concept"; docs/design.md §6).
//!
//! Per ice level and replicate (a terrain layout):
//! 1. lay out the terrain (seeded), log a **randomised** dataset (uniform actions);
//! 2. plan on it: the **behaviour policy**, which is also the "Randomized Experiment" method;
//! 3. per veto probability, log the **observational** dataset with that policy, ε-greedy,
//!    through the safety controller (logged action = executed action, with its exact
//!    propensity);
//! 4. plan on each observational log with the Regression moments, and with IPW and DR under
//!    each propensity model;
//! 5. run the trials of every method on the same environment, with the same trial seeds.
//!
//! All four plans share the supporting states (a track-aligned grid, §4.1 "given"), the terrain
//! friction at them (`support_feature`), the kernel, the reward expression and the terminal rows.
use super::env::{
    collect, run_trial, CollectionPlan, Controller, EpsilonGreedy, Greedy, RaceEnv, StartSpread,
    UniformDriver,
};
use super::report::{self, Method, PropensityModel, TrialRecord};
use super::safety::SafetyController;
use super::terrain::Terrain;
use super::track::EllipseTrack;
use super::vehicle::VehicleParams;
use super::{ActionGrid, RaceError};
use causalnav_core::estimate::EstimateError;
use causalnav_core::estimate::{
    Dataset, EstimatorKind, EstimatorSettings, MomentEstimator, Overlap, PropensityOn,
    PropensitySource,
};
use causalnav_core::pipeline::{problem_for, SupportField};
use causalnav_core::plan::{
    ChainDiagnostics, ChainSettings, Evaluation, PairStatus, PlanProblem, PlannerSettings, Policy,
    PolicyIteration, RewardSpec,
};
use causalnav_core::{CancelFlag, QueryPoints};
use indicatif::{ProgressBar, ProgressStyle};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The supporting states: a grid in track coordinates (arc × lateral × relative heading), with
/// rings of off-track states just outside both edges that are pinned at the crash value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackSupport {
    /// Stations along the centreline.
    pub arc_stations: usize,
    /// Lateral offsets inside the band (cell centres of an even split of the width).
    pub lateral_in_track: usize,
    /// Off-track rings per side, continuing the lateral spacing (Dirichlet rows, §4.4).
    pub terminal_rings: usize,
    /// Relative headings, evenly spread over `±heading_span`.
    pub headings: usize,
    /// Largest |heading − tangent| of the grid, rad.
    pub heading_span: f64,
    /// Kernel lengthscale per unit of support spacing (position: the larger of the arc and
    /// lateral spacing; heading: the heading spacing).
    pub lengthscale_per_spacing: f64,
}

/// The built support: states N × 3, the terminal flags, the kernel lengthscales and the
/// support spacing.
#[derive(Debug, Clone)]
pub struct SupportGrid {
    /// Supporting states (x, y, heading), row-major.
    pub states: Vec<f64>,
    /// Whether each state lies off the track.
    pub off_track: Vec<bool>,
    /// ARD lengthscales (x, y, heading), for the collocation evaluation.
    pub lengthscales: Vec<f64>,
    /// Support spacing per world dimension (x, y: the larger of the arc and lateral spacing;
    /// heading: the heading spacing), for the chain evaluation (`chain.spacing`). The grid is
    /// track-aligned, so in world (x, y, heading) it is scattered, and the chain's box rule
    /// (range / (N^{1/3} − 1)) would describe a box around the ring, not the grid.
    pub spacing: Vec<f64>,
}

impl TrackSupport {
    /// Lay the grid on `track`.
    pub fn build(&self, track: &EllipseTrack) -> SupportGrid {
        let hw = track.half_width();
        let delta = 2.0 * hw / self.lateral_in_track as f64;
        let mut lateral: Vec<(f64, bool)> = (0..self.lateral_in_track)
            .map(|j| (-hw + (j as f64 + 0.5) * delta, false))
            .collect();
        for r in 0..self.terminal_rings {
            let off = hw + (r as f64 + 0.5) * delta;
            lateral.push((-off, true));
            lateral.push((off, true));
        }
        let headings: Vec<f64> = if self.headings <= 1 {
            vec![0.0]
        } else {
            (0..self.headings)
                .map(|k| {
                    -self.heading_span
                        + 2.0 * self.heading_span * k as f64 / (self.headings - 1) as f64
                })
                .collect()
        };
        let lap = track.lap_length();
        let mut states = Vec::new();
        let mut off_track = Vec::new();
        for i in 0..self.arc_stations {
            let arc = lap * i as f64 / self.arc_stations as f64;
            for &(d, off) in &lateral {
                for &h in &headings {
                    states.extend_from_slice(&track.to_world(arc, d, h));
                    off_track.push(off);
                }
            }
        }
        let arc_spacing = lap / self.arc_stations as f64;
        let heading_spacing = if self.headings <= 1 {
            self.heading_span.max(0.5)
        } else {
            2.0 * self.heading_span / (self.headings - 1) as f64
        };
        let pos_spacing = arc_spacing.max(delta);
        let spacing = vec![pos_spacing, pos_spacing, heading_spacing];
        SupportGrid {
            states,
            off_track,
            lengthscales: spacing
                .iter()
                .map(|h| self.lengthscale_per_spacing * h)
                .collect(),
            spacing,
        }
    }
}

/// Every setting of the experiment (quick and full presets below).
#[derive(Debug, Clone, PartialEq)]
pub struct RaceSettings {
    /// Master seed: terrains, logs and trials derive their seeds from it.
    pub seed: u64,
    /// Ice coverage levels (fraction of terrain cells).
    pub ice_levels: Vec<f64>,
    /// Environments (terrain layouts, with their logs and plans) per ice level.
    pub replicates: usize,
    /// Veto probabilities of the safety controller; one observational log per value and
    /// terrain (this list, not `safety.p_veto`, is what runs).
    pub p_veto: Vec<f64>,
    /// Propensity models for IPW and DR; one IPW and one DR plan per model and log.
    pub propensity_models: Vec<PropensityModel>,
    /// Evaluation trials per method and replicate.
    pub trials_per_replicate: usize,
    /// Steps per trial.
    pub steps_per_trial: usize,
    /// Transitions in the randomised log.
    pub random_transitions: usize,
    /// Transitions in the observational (safety-biased) log.
    pub biased_transitions: usize,
    /// Longest logging episode, steps.
    pub episode_steps: usize,
    /// Probability of a uniformly random proposal in the behaviour policy.
    pub behaviour_epsilon: f64,
    /// Start distribution of logging episodes.
    pub logging_start: StartSpread,
    /// Start distribution of trials.
    pub trial_start: StartSpread,
    /// Semi-axes and half-width of the track, m.
    pub track: [f64; 3],
    /// Terrain cells along the track (two lanes each).
    pub cells_along: usize,
    /// Reward lost per crash.
    pub crash_penalty: f64,
    /// The vehicle model.
    pub vehicle: VehicleParams,
    /// The safety controller.
    pub safety: SafetyController,
    /// Supporting states.
    pub support: TrackSupport,
    /// Discount per step (set with the evaluation, see [`RaceSettings::with_evaluation`]).
    pub gamma: f64,
    /// Ridge λ (collocation only; the chain has none).
    pub lambda: f64,
    /// Policy-iteration cap.
    pub max_iterations: usize,
    /// The planner's evaluation (docs/design.md §4.3, §4.8).
    pub evaluation: Evaluation,
    /// Largest hold of the chain evaluation (`chain.max_hold`; unused by collocation).
    pub chain_max_hold: usize,
    /// Show an indicatif progress bar on stderr.
    pub show_progress: bool,
}

/// The discount per 0.1 s step under the chain evaluation: a horizon 1/(1−γ) of 33 steps
/// (3.3 s, about 30 m at the top speed of 10 m/s, a whole end bend of the ellipse).
pub const CHAIN_GAMMA: f64 = 0.97;

/// The discount per 0.1 s step under the collocation evaluation (docs/experiments/race-track.md,
/// "Why γ = 0.7"): the largest at which collocation settled, a ≈ 0.3 s horizon.
pub const COLLOCATION_GAMMA: f64 = 0.7;

impl RaceSettings {
    /// The paper's run: one environment per ice level, 50 trials × 20000 steps in each, on the
    /// chain evaluation (the planner's default).
    pub fn full(seed: u64) -> Self {
        Self {
            seed,
            ice_levels: vec![0.0, 0.2, 0.4, 0.6, 0.8],
            replicates: 1,
            p_veto: vec![1.0],
            propensity_models: vec![PropensityModel::Feature],
            trials_per_replicate: 50,
            steps_per_trial: 20_000,
            random_transitions: 30_000,
            biased_transitions: 30_000,
            episode_steps: 200,
            behaviour_epsilon: 0.3,
            logging_start: StartSpread {
                lateral_fraction: 0.75,
                heading: 0.5,
            },
            trial_start: StartSpread {
                lateral_fraction: 0.0,
                heading: 0.0,
            },
            track: [30.0, 18.0, 4.0],
            cells_along: 24,
            crash_penalty: 50.0,
            vehicle: VehicleParams::default(),
            safety: SafetyController::default(),
            support: TrackSupport {
                arc_stations: 96,
                lateral_in_track: 5,
                terminal_rings: 2,
                headings: 3,
                heading_span: 0.6,
                lengthscale_per_spacing: 1.0,
            },
            gamma: CHAIN_GAMMA,
            lambda: 1e-6,
            max_iterations: 30,
            evaluation: Evaluation::Chain,
            chain_max_hold: causalnav_core::plan::ChainSettings::default().max_hold,
            show_progress: true,
        }
    }

    /// The same run on another evaluation, with that evaluation's discount (chain:
    /// [`CHAIN_GAMMA`]; collocation: [`COLLOCATION_GAMMA`], which reproduces the published
    /// collocation tables).
    pub fn with_evaluation(self, evaluation: Evaluation) -> Self {
        let gamma = match evaluation {
            Evaluation::Chain => CHAIN_GAMMA,
            Evaluation::Collocation => COLLOCATION_GAMMA,
        };
        Self {
            evaluation,
            gamma,
            ..self
        }
    }

    /// The CI-sized run: same physics and methods, fewer and shorter trials, coarser support.
    pub fn quick(seed: u64) -> Self {
        Self {
            replicates: 1,
            trials_per_replicate: 4,
            steps_per_trial: 1_500,
            random_transitions: 8_000,
            biased_transitions: 8_000,
            support: TrackSupport {
                arc_stations: 64,
                lateral_in_track: 4,
                terminal_rings: 1,
                headings: 3,
                heading_span: 0.6,
                lengthscale_per_spacing: 1.0,
            },
            max_iterations: 20,
            ..Self::full(seed)
        }
    }

    /// The overlap study (docs/experiments/race-track.md, "Overlap study"): veto probabilities
    /// 1, 0.9 and 0.7, the three propensity models, five terrain layouts per ice level; the
    /// CIs are over terrains. The support is the quick run's (1152 states), the logs 10000
    /// transitions and the trials 4 × 1500 steps per policy, so that 25 terrains × 22 plans
    /// fit in 45 minutes on the 2-core machine.
    pub fn study(seed: u64) -> Self {
        Self {
            replicates: 5,
            p_veto: vec![1.0, 0.9, 0.7],
            propensity_models: PropensityModel::ALL.to_vec(),
            trials_per_replicate: 4,
            steps_per_trial: 1_500,
            random_transitions: 10_000,
            biased_transitions: 10_000,
            ..Self::quick(seed)
        }
    }

    /// The CI-sized overlap study: every option of [`RaceSettings::study`] exercised (two veto
    /// probabilities, the three propensity models, two terrains), at one ice level, on a
    /// coarser support and short trials.
    pub fn study_quick(seed: u64) -> Self {
        Self {
            ice_levels: vec![0.6],
            replicates: 2,
            p_veto: vec![1.0, 0.7],
            propensity_models: PropensityModel::ALL.to_vec(),
            trials_per_replicate: 2,
            steps_per_trial: 500,
            random_transitions: 3_000,
            biased_transitions: 3_000,
            support: TrackSupport {
                arc_stations: 32,
                ..Self::quick(seed).support
            },
            max_iterations: 15,
            ..Self::quick(seed)
        }
    }

    /// The policies planned per terrain: the Randomized Experiment, then per veto probability
    /// Regression and IPW and DR per propensity model.
    pub fn plans_per_terrain(&self) -> usize {
        1 + self.p_veto.len() * (1 + 2 * self.propensity_models.len())
    }

    /// The track.
    pub fn build_track(&self) -> Result<EllipseTrack, RaceError> {
        Ok(EllipseTrack::new(
            self.track[0],
            self.track[1],
            self.track[2],
        )?)
    }

    /// The planner's reward: progress rate of the commanded speed along the local track
    /// direction, per step. The direction is the tangent of the ellipse's level set through
    /// (x, y), so it is defined off the centreline too. Known to the planner (only the motion
    /// model is learned).
    pub fn reward_expression(&self) -> String {
        let (a2, b2) = (self.track[0] * self.track[0], self.track[1] * self.track[1]);
        format!(
            "v * math::cos(heading - math::atan2(x / {a2}, -y / {b2})) * {}",
            self.vehicle.dt
        )
    }
}

/// SplitMix64: derive independent seeds from (master, stream tags).
pub fn derive_seed(master: u64, tags: &[u64]) -> u64 {
    let mut z = master;
    for &t in tags {
        z = z.wrapping_add(t.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// A planned policy driving the car.
pub struct PlannedController<'a>(pub &'a Policy);

impl Controller for PlannedController<'_> {
    fn act(&self, pose: &[f64; 3], friction: f64) -> Result<(usize, bool), RaceError> {
        let ans = self.0.action(pose, &[friction])?;
        Ok((ans.action, ans.out_of_support))
    }
}

/// Overlap of the aggressive actions at ice supporting states (docs/design.md §3.4 classes):
/// shares of those (state, action) pairs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IceOverlap {
    /// Pairs counted (on-track ice supporting states × aggressive actions).
    pub pairs: usize,
    /// Share with no neighbour in N(u) that took the action (`n_a = 0`).
    pub none: f64,
    /// Share with neighbours but an effective sample size below 5.
    pub thin: f64,
    /// Share where some neighbour's propensity was clipped.
    pub clipped: f64,
    /// Share that is a DR fallback (the outcome model alone).
    pub fallback: f64,
    /// Neighbours in N(u) with an aggressive action, per on-track ice supporting state.
    pub aggressive_neighbours: f64,
    /// Share of those neighbours that are themselves on ice: below 1, IPW and DR average in
    /// the outcomes of other surfaces, which no propensity reweighting undoes.
    pub aggressive_neighbours_on_ice: f64,
}

/// Per on-track ice supporting state, the neighbours in N(u) that took an aggressive action:
/// their mean count and the share of them logged on ice.
fn ice_neighbourhoods(
    env: &RaceEnv,
    est: &MomentEstimator,
    points: &QueryPoints,
    support: &SupportGrid,
    support_feature: &[f64],
    threshold: f64,
) -> Result<(f64, f64), RaceError> {
    let data = est.dataset();
    let dc = data.feature_dim();
    let nbhd = est.neighbourhoods(points)?;
    let (mut states, mut aggressive, mut on_ice) = (0usize, 0usize, 0usize);
    for (i, rows) in nbhd.iter().enumerate() {
        if support.off_track[i] || support_feature[i] >= threshold {
            continue;
        }
        states += 1;
        for &(row, _) in rows {
            let mu = data.feature[row * dc];
            if env.grid.command(data.action[row] as usize).is_aggressive() {
                aggressive += 1;
                on_ice += usize::from(mu < threshold);
            }
        }
    }
    let per_state = if states == 0 {
        f64::NAN
    } else {
        aggressive as f64 / states as f64
    };
    let share = if aggressive == 0 {
        f64::NAN
    } else {
        on_ice as f64 / aggressive as f64
    };
    Ok((per_state, share))
}

/// What one plan did (for the diagnostics CSV).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanRecord {
    /// The method.
    pub method: Method,
    /// Veto probability of the log it planned on (`None`: the randomised log).
    pub p_veto: Option<f64>,
    /// Ice coverage.
    pub ice: f64,
    /// Replicate.
    pub replicate: usize,
    /// Transitions the moments were estimated from.
    pub transitions: usize,
    /// Logged rows with an aggressive action on ice.
    pub logged_aggressive_on_ice: usize,
    /// Smallest logged propensity among them (NaN when none): the overlap the veto left.
    pub min_propensity_aggressive_on_ice: f64,
    /// Overlap classes of the aggressive-on-ice pairs at the supporting states.
    pub ice_overlap: IceOverlap,
    /// Policy-iteration steps.
    pub iterations: usize,
    /// How the iteration ended.
    pub termination: String,
    /// Fraction of (on-track support state, action) pairs without defined moments.
    pub unavailable: f64,
    /// Same, restricted to aggressive actions at ice supporting states.
    pub unavailable_aggressive_on_ice: f64,
    /// Mean estimated yaw rate (Δheading / dt) of aggressive actions at ice supporting states,
    /// over the defined pairs (rad/s): the optimism diagnostic.
    pub aggressive_ice_yaw_rate: f64,
    /// Mean estimated yaw rate of the same pairs in the commanded direction (rad/s). Unlike
    /// the |·| above, noise in a thin estimate does not push it up.
    pub aggressive_ice_yaw_signed: f64,
    /// RMS error of those estimates against each action's true value (rad/s).
    pub aggressive_ice_yaw_rmse: f64,
    /// Fraction of on-track supporting states whose planned action is aggressive.
    pub aggressive_at_support: f64,
    /// Seconds spent estimating and planning.
    pub seconds: f64,
    /// Of which estimating the moment field.
    pub estimate_seconds: f64,
    /// RMS of one step's displacement over the lengthscale per state dimension (§4.3 premise;
    /// a collocation diagnostic, here the lengthscale is one support spacing).
    pub step_over_lengthscale: Vec<f64>,
    /// The evaluation that ran.
    pub evaluation: Evaluation,
    /// The chain's diagnostics under the returned policy (chain only).
    pub chain: Option<ChainDiagnostics>,
}

/// Everything the experiment produced.
#[derive(Debug, Clone)]
pub struct RaceOutcome {
    /// Every trial.
    pub records: Vec<TrialRecord>,
    /// Every plan.
    pub plans: Vec<PlanRecord>,
    /// The summary per (p_veto, method, ice).
    pub cells: Vec<report::CellSummary>,
    /// IPW and DR against Regression per (p_veto, ice).
    pub comparisons: Vec<report::Comparison>,
    /// The aggressive-on-ice overlap and yaw rate per (p_veto, method, ice).
    pub overlap: Vec<OverlapRow>,
    /// The printed table.
    pub table: String,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// A plan and its diagnostics.
pub struct Planned {
    /// The policy.
    pub policy: Policy,
    /// What the plan did.
    pub record: PlanRecord,
}

fn estimator_settings(method: Method) -> EstimatorSettings {
    let estimator = match method {
        Method::Regression | Method::Randomized => EstimatorKind::Regression,
        Method::Ipw(_) => EstimatorKind::Ipw,
        Method::Dr(_) => EstimatorKind::Dr,
    };
    let (propensity, propensity_on) = match method.propensity() {
        Some(PropensityModel::StateFeature) => {
            (PropensitySource::Estimated, PropensityOn::StateFeature)
        }
        Some(PropensityModel::Logged) => (PropensitySource::Logged, PropensityOn::Feature),
        Some(PropensityModel::Feature) | None => {
            (PropensitySource::Estimated, PropensityOn::Feature)
        }
    };
    EstimatorSettings {
        estimator,
        propensity,
        propensity_on,
        // Body-frame shifts are heading-invariant (§3.1, §3.2), so heading leaves the metric.
        exclude: vec!["heading".into()],
        ..EstimatorSettings::default()
    }
}

/// Which (support state, action) pairs are aggressive actions at ice supporting states.
fn aggressive_on_ice(env: &RaceEnv, friction: f64, threshold: f64, a: usize) -> bool {
    friction < threshold && env.grid.command(a).is_aggressive()
}

/// How many rows of `data` are aggressive actions on ice, and the smallest logged propensity
/// among them (NaN when there are none or the log has no propensities).
fn logged_aggressive_on_ice(env: &RaceEnv, data: &Dataset, threshold: f64) -> (usize, f64) {
    let dc = data.feature_dim();
    let mut n = 0usize;
    let mut min = f64::NAN;
    for i in 0..data.len {
        let (a, mu) = (data.action[i] as usize, data.feature[i * dc]);
        if aggressive_on_ice(env, mu, threshold, a) {
            n += 1;
            if let Some(b) = data.propensity.as_ref().and_then(|p| p.get(i)) {
                min = if min.is_nan() { *b } else { min.min(*b) };
            }
        }
    }
    (n, min)
}

/// Estimate the moments at the supporting states from `data` with `kind`, then plan (§3, §4).
#[allow(clippy::too_many_arguments)]
pub fn plan_with(
    settings: &RaceSettings,
    env: &RaceEnv,
    support: &SupportGrid,
    support_feature: &[f64],
    truth: &[f64],
    data: Arc<Dataset>,
    method: Method,
    p_veto: Option<f64>,
    ice: f64,
    replicate: usize,
) -> Result<Planned, RaceError> {
    let t0 = Instant::now();
    let valid = estimator_settings(method).validate(&data.schema)?;
    let transitions = data.len;
    let logged = logged_aggressive_on_ice(env, &data, settings.safety.friction_threshold);
    let est = MomentEstimator::new(data, valid)?;
    let (ds, dc) = (est.dataset().state_dim(), est.dataset().feature_dim());
    let points = QueryPoints::from_parts(&support.states, support_feature, ds, dc)
        .map_err(EstimateError::from)?;
    let field = SupportField {
        support: support.states.clone(),
        support_feature: support_feature.to_vec(),
        moments: est.field(&points)?,
        logged_reward: None,
        failure: None,
    };
    let estimate_seconds = t0.elapsed().as_secs_f64();
    let neighbours = ice_neighbourhoods(
        env,
        &est,
        &points,
        support,
        support_feature,
        settings.safety.friction_threshold,
    )?;
    let terminal = support
        .off_track
        .iter()
        .map(|&off| off.then_some(-settings.crash_penalty))
        .collect();
    let problem = problem_for(est.dataset(), field, Some(terminal));
    let plan_settings = PlannerSettings {
        evaluation: settings.evaluation,
        chain: ChainSettings {
            max_hold: settings.chain_max_hold,
            // The track-aligned grid is scattered in world coordinates: give its spacing.
            spacing: Some(support.spacing.clone()),
            // The out column keeps its default, the lowest attainable value (= a crash here):
            // mass leaving the support crosses the off-track rings or turns more than
            // heading_span from the track direction (docs/experiments/race-track.md).
            ..ChainSettings::default()
        },
        lengthscales: Some(support.lengthscales.clone()),
        lambda: settings.lambda,
        gamma: settings.gamma,
        max_iterations: settings.max_iterations,
        reward: RewardSpec::Expression {
            expr: settings.reward_expression(),
        },
        ..PlannerSettings::default()
    };
    let valid = plan_settings
        .validate()
        .map_err(causalnav_core::plan::PlanError::from)?;
    let outcome = PolicyIteration::run(&problem, &valid, &mut |_| {}, CancelFlag::never())?;
    let record = plan_record(
        settings,
        env,
        truth,
        support,
        support_feature,
        &problem,
        &outcome.policy,
        PlanMeta {
            method,
            p_veto,
            ice,
            replicate,
            transitions,
            logged,
            neighbours,
            iterations: outcome.reports.len(),
            termination: format!("{:?}", outcome.termination),
            seconds: t0.elapsed().as_secs_f64(),
            estimate_seconds,
            step_over_lengthscale: outcome.step_scale.rms.clone(),
            evaluation: settings.evaluation,
            chain: outcome.chain.clone(),
        },
    );
    Ok(Planned {
        policy: outcome.policy,
        record,
    })
}

struct PlanMeta {
    method: Method,
    p_veto: Option<f64>,
    ice: f64,
    replicate: usize,
    transitions: usize,
    logged: (usize, f64),
    neighbours: (f64, f64),
    iterations: usize,
    termination: String,
    seconds: f64,
    estimate_seconds: f64,
    step_over_lengthscale: Vec<f64>,
    evaluation: Evaluation,
    chain: Option<ChainDiagnostics>,
}

#[allow(clippy::too_many_arguments)]
fn plan_record(
    settings: &RaceSettings,
    env: &RaceEnv,
    truth: &[f64],
    support: &SupportGrid,
    support_feature: &[f64],
    problem: &PlanProblem,
    policy: &Policy,
    meta: PlanMeta,
) -> PlanRecord {
    let a_n = env.grid.len();
    let status = policy.pair_status();
    let planned = policy.actions_at_support();
    let threshold = settings.safety.friction_threshold;
    let (mut on_pairs, mut on_unavail) = (0usize, 0usize);
    let (mut ice_aggr, mut ice_aggr_unavail) = (0usize, 0usize);
    let (mut yaw_sum, mut yaw_n) = (0.0, 0usize);
    let (mut signed_sum, mut sq_sum) = (0.0, 0.0);
    let (mut on_states, mut aggr_states) = (0usize, 0usize);
    let (mut none, mut thin, mut clipped, mut fallback) = (0usize, 0usize, 0usize, 0usize);
    let m = &problem.moments;
    for i in 0..support.off_track.len() {
        if support.off_track[i] {
            continue;
        }
        on_states += 1;
        if planned
            .get(i)
            .is_some_and(|&a| env.grid.command(a).is_aggressive())
        {
            aggr_states += 1;
        }
        for a in 0..a_n {
            let unavailable = status.get(i * a_n + a) == Some(&PairStatus::Unavailable);
            on_pairs += 1;
            on_unavail += usize::from(unavailable);
            if aggressive_on_ice(env, support_feature[i], threshold, a) {
                ice_aggr += 1;
                ice_aggr_unavail += usize::from(unavailable);
                let d = m.diagnostics(i, a);
                none += usize::from(d.overlap == Overlap::None);
                thin += usize::from(d.overlap == Overlap::Thin);
                clipped += usize::from(d.n_clipped > 0);
                fallback += usize::from(d.fallback);
                let dpsi = m.mu(i, a)[2];
                if !unavailable && dpsi.is_finite() {
                    yaw_sum += dpsi.abs() / settings.vehicle.dt;
                    let signed = dpsi * env.grid.command(a).w.signum() / settings.vehicle.dt;
                    signed_sum += signed;
                    sq_sum += (signed - truth[a]).powi(2);
                    yaw_n += 1;
                }
            }
        }
    }
    let frac = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    PlanRecord {
        method: meta.method,
        p_veto: meta.p_veto,
        ice: meta.ice,
        replicate: meta.replicate,
        transitions: meta.transitions,
        logged_aggressive_on_ice: meta.logged.0,
        min_propensity_aggressive_on_ice: meta.logged.1,
        ice_overlap: IceOverlap {
            pairs: ice_aggr,
            none: frac(none, ice_aggr),
            thin: frac(thin, ice_aggr),
            clipped: frac(clipped, ice_aggr),
            fallback: frac(fallback, ice_aggr),
            aggressive_neighbours: meta.neighbours.0,
            aggressive_neighbours_on_ice: meta.neighbours.1,
        },
        iterations: meta.iterations,
        termination: meta.termination,
        unavailable: frac(on_unavail, on_pairs),
        unavailable_aggressive_on_ice: frac(ice_aggr_unavail, ice_aggr),
        aggressive_ice_yaw_rate: if yaw_n == 0 {
            f64::NAN
        } else {
            yaw_sum / yaw_n as f64
        },
        aggressive_ice_yaw_signed: if yaw_n == 0 {
            f64::NAN
        } else {
            signed_sum / yaw_n as f64
        },
        aggressive_ice_yaw_rmse: if yaw_n == 0 {
            f64::NAN
        } else {
            (sq_sum / yaw_n as f64).sqrt()
        },
        aggressive_at_support: frac(aggr_states, on_states),
        seconds: meta.seconds,
        estimate_seconds: meta.estimate_seconds,
        step_over_lengthscale: meta.step_over_lengthscale,
        evaluation: meta.evaluation,
        chain: meta.chain,
    }
}

/// Per action, the true mean yaw rate on ice in the commanded direction (rad/s, Monte Carlo
/// over `samples` steps; NaN for non-aggressive actions). The body-frame motion depends on the
/// pose only through the friction, so one value per action holds at every ice state.
pub fn true_ice_yaw_rates(
    vehicle: &VehicleParams,
    grid: &ActionGrid,
    samples: usize,
    seed: u64,
) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    grid.commands()
        .iter()
        .map(|&cmd| {
            if !cmd.is_aggressive() {
                return f64::NAN;
            }
            let mut s = 0.0;
            for _ in 0..samples {
                s += vehicle
                    .step([0.0, 0.0, 0.0], super::terrain::MU_ICE, cmd, &mut rng)
                    .pose[2];
            }
            s / samples as f64 * cmd.w.signum() / vehicle.dt
        })
        .collect()
}

fn plans_csv(plans: &[PlanRecord], true_yaw: f64) -> String {
    let mut s = String::from(
        "method,p_veto,ice,replicate,transitions,iterations,termination,unavailable,\
         unavailable_aggressive_on_ice,aggressive_ice_yaw_rate,true_aggressive_ice_yaw_rate,\
         aggressive_at_support,seconds,step_over_lengthscale_rms,evaluation,chain_mean_hold,\
         chain_max_hold,chain_out_mass,chain_nonzeros_per_row,logged_aggressive_on_ice,\
         min_propensity_aggressive_on_ice,ice_pairs,ice_none,ice_thin,ice_clipped,\
         ice_fallback,estimate_seconds,ice_aggressive_neighbours,\
         ice_aggressive_neighbours_on_ice,aggressive_ice_yaw_signed,aggressive_ice_yaw_rmse\n",
    );
    for p in plans {
        let chain = p.chain.as_ref().map_or_else(
            || ",,,".to_string(),
            |c| {
                format!(
                    "{:.3},{},{:.5},{:.2}",
                    c.mean_hold, c.max_hold, c.mean_out_mass, c.nonzeros_per_row
                )
            },
        );
        let evaluation = match p.evaluation {
            Evaluation::Chain => "chain",
            Evaluation::Collocation => "collocation",
        };
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.2},{},{evaluation},{chain},\
             {},{:.6},{},{:.4},{:.4},{:.4},{:.4},{:.2},{:.3},{:.4},{:.4},{:.4}",
            p.method.label(),
            report::p_label(p.p_veto),
            p.ice,
            p.replicate,
            p.transitions,
            p.iterations,
            p.termination,
            p.unavailable,
            p.unavailable_aggressive_on_ice,
            p.aggressive_ice_yaw_rate,
            true_yaw,
            p.aggressive_at_support,
            p.seconds,
            p.step_over_lengthscale
                .iter()
                .map(|r| format!("{r:.3}"))
                .collect::<Vec<_>>()
                .join(";"),
            p.logged_aggressive_on_ice,
            p.min_propensity_aggressive_on_ice,
            p.ice_overlap.pairs,
            p.ice_overlap.none,
            p.ice_overlap.thin,
            p.ice_overlap.clipped,
            p.ice_overlap.fallback,
            p.estimate_seconds,
            p.ice_overlap.aggressive_neighbours,
            p.ice_overlap.aggressive_neighbours_on_ice,
            p.aggressive_ice_yaw_signed,
            p.aggressive_ice_yaw_rmse,
        );
    }
    s
}

/// The aggressive-on-ice overlap and the estimated yaw rate of one (p_veto, method, ice),
/// averaged over its terrains.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlapRow {
    /// The method.
    pub method: Method,
    /// Veto probability of its log (`None`: the randomised log).
    pub p_veto: Option<f64>,
    /// Ice coverage.
    pub ice: f64,
    /// Terrains averaged.
    pub terrains: usize,
    /// Logged aggressive-on-ice rows per log.
    pub logged: f64,
    /// Smallest logged propensity of an aggressive action on ice, over the terrains' logs.
    pub min_propensity: f64,
    /// Mean shares of the aggressive-on-ice pairs per overlap class.
    pub overlap: IceOverlap,
    /// Mean share of those pairs the planner had no moments for.
    pub unavailable: f64,
    /// Estimated |yaw rate| of aggressive actions at ice states (rad/s), mean ± CI over
    /// terrains.
    pub yaw_rate: crate::report::MeanCi,
    /// The simulator's true value.
    pub true_yaw_rate: f64,
    /// Estimated yaw rate in the commanded direction (rad/s), mean over terrains.
    pub yaw_signed: f64,
    /// RMS error of the estimated yaw rates against the truth (rad/s), mean over terrains.
    pub yaw_rmse: f64,
}

fn finite_mean(v: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for x in v.filter(|x| x.is_finite()) {
        sum += x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// One [`OverlapRow`] per (p_veto, method, ice) present in `plans`, in the plans' order.
pub fn overlap_summary(plans: &[PlanRecord], true_yaw: f64) -> Vec<OverlapRow> {
    let key = |p: &PlanRecord| (p.method, p.p_veto.map(f64::to_bits), p.ice.to_bits());
    let mut keys: Vec<_> = plans.iter().map(key).collect();
    keys.sort_by(|a, b| {
        (b.1.map(f64::from_bits).unwrap_or(-1.0))
            .total_cmp(&a.1.map(f64::from_bits).unwrap_or(-1.0))
            .then(a.0.cmp(&b.0))
            .then(f64::from_bits(a.2).total_cmp(&f64::from_bits(b.2)))
    });
    keys.dedup();
    keys.into_iter()
        .map(|k| {
            let group: Vec<&PlanRecord> = plans.iter().filter(|p| key(p) == k).collect();
            let mean = |f: &dyn Fn(&PlanRecord) -> f64| finite_mean(group.iter().map(|p| f(p)));
            let yaw: Vec<f64> = group
                .iter()
                .map(|p| p.aggressive_ice_yaw_rate)
                .filter(|x| x.is_finite())
                .collect();
            OverlapRow {
                method: k.0,
                p_veto: k.1.map(f64::from_bits),
                ice: f64::from_bits(k.2),
                terrains: group.len(),
                logged: mean(&|p| p.logged_aggressive_on_ice as f64),
                min_propensity: group
                    .iter()
                    .map(|p| p.min_propensity_aggressive_on_ice)
                    .filter(|x| x.is_finite())
                    .fold(f64::NAN, f64::min),
                overlap: IceOverlap {
                    pairs: group.iter().map(|p| p.ice_overlap.pairs).sum(),
                    none: mean(&|p| p.ice_overlap.none),
                    thin: mean(&|p| p.ice_overlap.thin),
                    clipped: mean(&|p| p.ice_overlap.clipped),
                    fallback: mean(&|p| p.ice_overlap.fallback),
                    aggressive_neighbours: mean(&|p| p.ice_overlap.aggressive_neighbours),
                    aggressive_neighbours_on_ice: mean(&|p| {
                        p.ice_overlap.aggressive_neighbours_on_ice
                    }),
                },
                unavailable: mean(&|p| p.unavailable_aggressive_on_ice),
                yaw_rate: crate::report::mean_ci95(&yaw),
                true_yaw_rate: true_yaw,
                yaw_signed: mean(&|p| p.aggressive_ice_yaw_signed),
                yaw_rmse: mean(&|p| p.aggressive_ice_yaw_rmse),
            }
        })
        .collect()
}

fn overlap_csv(rows: &[OverlapRow]) -> String {
    let mut s = String::from(
        "method,p_veto,ice,terrains,logged_aggressive_on_ice,min_propensity,pairs,none,thin,\
         clipped,fallback,unavailable,yaw_rate_mean,yaw_rate_ci95,true_yaw_rate,\
         aggressive_neighbours,aggressive_neighbours_on_ice,yaw_signed,yaw_rmse\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{:.1},{:.6},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.2},{:.4},{:.4},{:.4}",
            r.method.label(),
            report::p_label(r.p_veto),
            r.ice,
            r.terrains,
            r.logged,
            r.min_propensity,
            r.overlap.pairs,
            r.overlap.none,
            r.overlap.thin,
            r.overlap.clipped,
            r.overlap.fallback,
            r.unavailable,
            r.yaw_rate.mean,
            r.yaw_rate.half_width,
            r.true_yaw_rate,
            r.overlap.aggressive_neighbours,
            r.overlap.aggressive_neighbours_on_ice,
            r.yaw_signed,
            r.yaw_rmse
        );
    }
    s
}

fn overlap_table(rows: &[OverlapRow]) -> String {
    let mut s = String::new();
    let _ =
        writeln!(
        s,
        "{:>6} | {:>5} | {:<22} | {:>7} | {:>8} | {:>5} | {:>5} | {:>5} | {:>5} | {:>5} | {:>9} | {:>5} | {:>15}",
        "p_veto", "ice", "method", "logged", "min b", "none", "thin", "clip", "fallb", "unav.",
        "nbrs (ice)", "|yaw|", "yaw (true) rmse"
    );
    let _ = writeln!(s, "{}", "-".repeat(150));
    for r in rows.iter().filter(|r| r.ice > 0.0) {
        let _ = writeln!(
            s,
            "{:>6} | {:>4.0}% | {:<22} | {:>7.0} | {:>8.4} | {:>5.2} | {:>5.2} | {:>5.2} | {:>5.2} | {:>5.2} | {:>4.1} ({:.2}) | {:>5.2} | {:>5.2} ({:.2}) {:.2}",
            r.p_veto.map_or_else(|| "-".to_string(), |v| v.to_string()),
            100.0 * r.ice,
            r.method.label(),
            r.logged,
            r.min_propensity,
            r.overlap.none,
            r.overlap.thin,
            r.overlap.clipped,
            r.overlap.fallback,
            r.unavailable,
            r.overlap.aggressive_neighbours,
            r.overlap.aggressive_neighbours_on_ice,
            r.yaw_rate.mean,
            r.yaw_signed,
            r.true_yaw_rate,
            r.yaw_rmse
        );
    }
    s
}

fn progress_bar(settings: &RaceSettings) -> ProgressBar {
    let plans = settings.plans_per_terrain() as u64;
    let per_env = plans * (settings.trials_per_replicate * settings.steps_per_trial) as u64;
    // Weigh each plan like 5% of a replicate's trial steps, so the bar moves during planning.
    let plan_weight = (per_env / 20).max(1);
    let total = settings.ice_levels.len() as u64
        * settings.replicates as u64
        * (per_env + plans * plan_weight);
    if !settings.show_progress {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {bar:40} {percent:>3}% eta {eta} {msg}",
    ) {
        bar.set_style(style);
    }
    bar
}

/// Run the experiment and write its files into `out_dir`.
pub fn run(settings: &RaceSettings, out_dir: &Path) -> Result<RaceOutcome, RaceError> {
    std::fs::create_dir_all(out_dir).map_err(|e| RaceError::Io {
        path: out_dir.to_path_buf(),
        source: e,
    })?;
    let track = settings.build_track()?;
    let grid = ActionGrid::default();
    let support = settings.support.build(&track);
    let truth = true_ice_yaw_rates(
        &settings.vehicle,
        &grid,
        2000,
        derive_seed(settings.seed, &[u64::MAX]),
    );
    let bar = progress_bar(settings);
    let plans_per_terrain = settings.plans_per_terrain() as u64;
    let per_env =
        plans_per_terrain * (settings.trials_per_replicate * settings.steps_per_trial) as u64;
    let plan_weight = (per_env / 20).max(1);
    let mut records = Vec::new();
    let mut plans = Vec::new();
    for (li, &ice) in settings.ice_levels.iter().enumerate() {
        for rep in 0..settings.replicates {
            let tag = |stream: u64| derive_seed(settings.seed, &[li as u64, rep as u64, stream]);
            let terrain = Terrain::random(
                &track,
                settings.cells_along,
                ice,
                &mut StdRng::seed_from_u64(tag(0)),
            )?;
            let env = RaceEnv {
                track: track.clone(),
                terrain,
                vehicle: settings.vehicle,
                grid: grid.clone(),
                crash_penalty: settings.crash_penalty,
            };
            let support_feature: Vec<f64> = support
                .states
                .chunks_exact(3)
                .map(|s| env.observe(&[s[0], s[1], s[2]]).1)
                .collect();
            let logging = |transitions| CollectionPlan {
                transitions,
                max_episode_steps: settings.episode_steps,
                start: settings.logging_start,
            };
            bar.set_message(format!(
                "ice {:.0}% terrain {rep}: randomised log + plan",
                100.0 * ice
            ));
            let random = Arc::new(collect(
                &env,
                &UniformDriver,
                None,
                &logging(settings.random_transitions),
                "random",
                &mut StdRng::seed_from_u64(tag(1)),
            )?);
            let behaviour = plan_with(
                settings,
                &env,
                &support,
                &support_feature,
                &truth,
                random,
                Method::Randomized,
                None,
                ice,
                rep,
            )?;
            bar.inc(plan_weight);
            bar.set_message(format!(
                "ice {:.0}% terrain {rep}: observational logs",
                100.0 * ice
            ));
            // One log per veto probability, side by side (each is a serial rollout). The first
            // keeps the stream the single-log run always used.
            let logs: Result<Vec<Arc<Dataset>>, RaceError> = settings
                .p_veto
                .par_iter()
                .enumerate()
                .map(|(pi, &p_veto)| {
                    let greedy = PlannedController(&behaviour.policy);
                    let safety = SafetyController {
                        p_veto,
                        ..settings.safety
                    };
                    Ok(Arc::new(collect(
                        &env,
                        &EpsilonGreedy {
                            greedy: &Greedy(&greedy),
                            epsilon: settings.behaviour_epsilon,
                        },
                        Some(&safety),
                        &logging(settings.biased_transitions),
                        "observational",
                        &mut StdRng::seed_from_u64(tag(2 + 1000 * pi as u64)),
                    )?))
                })
                .collect();
            let mut planned = Vec::new();
            for (&p_veto, biased) in settings.p_veto.iter().zip(logs?) {
                bar.set_message(format!(
                    "ice {:.0}% terrain {rep} p_veto {p_veto}: plans",
                    100.0 * ice
                ));
                let mut methods = vec![Method::Regression];
                methods.extend(settings.propensity_models.iter().map(|&m| Method::Ipw(m)));
                methods.extend(settings.propensity_models.iter().map(|&m| Method::Dr(m)));
                for method in methods {
                    planned.push(plan_with(
                        settings,
                        &env,
                        &support,
                        &support_feature,
                        &truth,
                        biased.clone(),
                        method,
                        Some(p_veto),
                        ice,
                        rep,
                    )?);
                    bar.inc(plan_weight);
                }
            }
            planned.push(behaviour);
            bar.set_message(format!("ice {:.0}% terrain {rep}: trials", 100.0 * ice));
            let runs: Vec<(usize, usize)> = (0..planned.len())
                .flat_map(|k| (0..settings.trials_per_replicate).map(move |t| (k, t)))
                .collect();
            // Every (policy, trial) pair is one task, so short trials still fill both cores.
            let results: Result<Vec<TrialRecord>, RaceError> = runs
                .into_par_iter()
                .map(|(k, trial)| {
                    let p = &planned[k];
                    let seed =
                        derive_seed(settings.seed, &[li as u64, rep as u64, 100 + trial as u64]);
                    // Every method meets the same noise and start in trial k.
                    let mut rng = StdRng::seed_from_u64(seed);
                    let metrics = run_trial(
                        &env,
                        &PlannedController(&p.policy),
                        settings.steps_per_trial,
                        settings.trial_start,
                        &mut rng,
                        || {},
                    )?;
                    bar.inc(settings.steps_per_trial as u64);
                    Ok(TrialRecord {
                        method: p.record.method,
                        p_veto: p.record.p_veto,
                        ice,
                        replicate: rep,
                        trial,
                        seed,
                        metrics,
                    })
                })
                .collect();
            records.extend(results?);
            plans.extend(planned.into_iter().map(|p| p.record));
        }
    }
    bar.finish_and_clear();
    records.sort_by(|a, b| {
        (a.method, a.replicate, a.trial)
            .cmp(&(b.method, b.replicate, b.trial))
            .then(a.ice.total_cmp(&b.ice))
            .then(
                b.p_veto
                    .unwrap_or(-1.0)
                    .total_cmp(&a.p_veto.unwrap_or(-1.0)),
            )
    });
    let cells = report::summarise(&records, &settings.ice_levels);
    let comparisons = report::compare(&records, &cells);
    let mut table = report::table(&cells, &settings.ice_levels);
    if !comparisons.is_empty() {
        table.push_str(
            "\nIPW and DR against Regression (reward; verdict by non-overlapping 95% CIs)\n",
        );
        table.push_str(&report::comparison_table(&comparisons));
    }
    let mut files = Vec::new();
    let mut write = |name: &str, text: &str| -> Result<(), RaceError> {
        files.push(
            report::write_file(out_dir, name, text).map_err(|e| RaceError::Io {
                path: out_dir.join(name),
                source: e,
            })?,
        );
        Ok(())
    };
    write("trials.csv", &report::trials_csv(&records))?;
    write("summary.csv", &report::summary_csv(&cells))?;
    // The mean true |yaw rate| of the aggressive actions (the others are NaN in `truth`).
    let true_yaw = finite_mean(truth.iter().map(|r| r.abs()));
    write("plans.csv", &plans_csv(&plans, true_yaw))?;
    write("comparison.csv", &report::comparison_csv(&comparisons))?;
    let overlap = overlap_summary(&plans, true_yaw);
    write("overlap.csv", &overlap_csv(&overlap))?;
    table.push_str("\nAggressive actions on ice: logged overlap, estimated yaw rate (per plan, mean over terrains)\n");
    table.push_str(&overlap_table(&overlap));
    for (name, svg) in report::figures(&cells) {
        write(&name, &svg)?;
    }
    write("table.txt", &table)?;
    write(
        "settings.txt",
        &format!("{settings:#?}\nreward = {}\n", settings.reward_expression()),
    )?;
    Ok(RaceOutcome {
        records,
        plans,
        cells,
        comparisons,
        overlap,
        table,
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn support_grid_pins_exactly_the_off_track_states() {
        let s = RaceSettings::quick(1);
        let track = s.build_track().unwrap();
        let g = s.support.build(&track);
        let sup = &s.support;
        let n = sup.arc_stations * (sup.lateral_in_track + 2 * sup.terminal_rings) * sup.headings;
        assert_eq!(g.off_track.len(), n);
        assert_eq!(g.states.len(), 3 * n);
        for (i, &off) in g.off_track.iter().enumerate() {
            let p = track.project(g.states[3 * i], g.states[3 * i + 1]);
            assert_eq!(off, !track.on_track(&p), "state {i}: lateral {}", p.lateral);
            let rel = track.relative_heading(&p, g.states[3 * i + 2]);
            assert!(rel.abs() <= sup.heading_span + 1e-9);
        }
        // Lengthscale = 1.0 × max(arc spacing, lateral spacing); heading: 1.0 × 0.6 rad.
        let arc = track.lap_length() / sup.arc_stations as f64;
        let lat = 2.0 * track.half_width() / sup.lateral_in_track as f64;
        assert!((g.lengthscales[0] - arc.max(lat)).abs() < 1e-12);
        assert!((g.lengthscales[2] - 0.6).abs() < 1e-12);
        // The chain's spacing is the same rule at one spacing per unit.
        assert_eq!(g.spacing.len(), 3);
        assert!((g.spacing[0] - arc.max(lat)).abs() < 1e-12);
        assert_eq!(g.spacing[0], g.spacing[1]);
        assert!((g.spacing[2] - 0.6).abs() < 1e-12);
    }

    #[test]
    fn each_evaluation_keeps_its_own_discount() {
        let chain = RaceSettings::full(1);
        assert_eq!(chain.evaluation, Evaluation::Chain);
        assert_eq!(chain.gamma, CHAIN_GAMMA);
        let colloc = RaceSettings::full(1).with_evaluation(Evaluation::Collocation);
        assert_eq!(colloc.gamma, COLLOCATION_GAMMA);
        // Everything else is the published collocation run's.
        assert_eq!(
            colloc.with_evaluation(Evaluation::Chain),
            RaceSettings::full(1)
        );
        assert_eq!(
            RaceSettings::quick(1)
                .with_evaluation(Evaluation::Collocation)
                .gamma,
            COLLOCATION_GAMMA
        );
    }

    #[test]
    fn derived_seeds_differ_by_stream_and_repeat() {
        let a = derive_seed(1, &[0, 0, 1]);
        assert_eq!(a, derive_seed(1, &[0, 0, 1]));
        assert_ne!(a, derive_seed(1, &[0, 0, 2]));
        assert_ne!(a, derive_seed(2, &[0, 0, 1]));
        assert_ne!(derive_seed(1, &[0, 1]), derive_seed(1, &[1, 0]));
    }

    #[test]
    fn reward_expression_points_along_the_counter_clockwise_tangent() {
        let s = RaceSettings::quick(1);
        let e = s.reward_expression();
        assert!(e.contains("x / 900") && e.contains("-y / 324"), "{e}");
        let track = s.build_track().unwrap();
        // atan2(x/a², −y/b²) is the tangent heading on the centreline.
        for k in 0..16 {
            let t = k as f64 * std::f64::consts::TAU / 16.0;
            let (x, y) = track.centre(t);
            let h = (x / 900.0).atan2(-y / 324.0);
            let d = super::super::track::wrap_angle(h - track.tangent_heading(t));
            assert!(d.abs() < 1e-12, "t = {t}: {d}");
        }
    }
}
