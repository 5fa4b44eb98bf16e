//! `causalnav experiment offroad`: the paper's field test (Table II) in simulation
//! (docs/design.md §6). Per terrain seed: generate the terrain, log the operator, check that the
//! hazard is real (the direct route driven fast and slow, the operator's own driving), then per
//! method and leg plan with a goal reward and drive closed-loop trials in rapier3d.
use super::env::{slope_at, state_vector, Drive, Failure, FieldRules};
use super::operator::{
    angle_diff, draw, log_operator, operator_distribution, LogError, LogSummary, Mode,
    OperatorSettings,
};
use super::planning::{plan_leg, FailureDiagnostics, OffroadPlanning, PlanningError};
use super::report::{
    write_csv, write_outputs, HazardRecord, OffroadTable, PathRecord, TrialRecord,
};
use super::terrain::{Terrain, TerrainSettings};
use super::vehicle::GroundShape;
use crate::mass::{stream_rng, Method};
use causalnav_core::estimate::EstimatorKind;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

/// Everything the experiment runs with (written to `settings.json`; docs/design.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffroadSettings {
    /// Terrain seeds are `seed, seed + 1, …` (this many).
    pub terrains: usize,
    /// Closed-loop trials per (terrain, leg, method).
    pub trials_per_leg: usize,
    /// Trials per (terrain, leg) of each hazard-check controller.
    pub hazard_trials: usize,
    /// Operator episodes logged per terrain.
    pub log_episodes: usize,
    /// Longest logged episode, control steps.
    pub log_steps: usize,
    /// Longest trial, s (then it is a failure: timed out).
    pub max_time_s: f64,
    /// Start position noise (sd per axis), m, and heading noise, rad.
    pub start_noise: [f64; 2],
    /// The terrain generator.
    pub terrain: TerrainSettings,
    /// Actions, noise, failure rules and the vehicle.
    pub rules: FieldRules,
    /// The operator.
    pub operator: OperatorSettings,
    /// The planners.
    pub planning: OffroadPlanning,
    /// Root seed (also the first terrain's seed).
    pub seed: u64,
}

impl OffroadSettings {
    /// The full run: 3 terrains × 3 legs × 6 methods × 20 trials.
    pub fn full(seed: u64) -> Self {
        Self {
            terrains: 3,
            trials_per_leg: 20,
            hazard_trials: 10,
            log_episodes: 120,
            log_steps: 300,
            max_time_s: 90.0,
            start_noise: [0.2, 0.1],
            terrain: TerrainSettings::default(),
            rules: FieldRules::default(),
            operator: OperatorSettings::default(),
            planning: OffroadPlanning::default(),
            seed,
        }
    }

    /// The CI-sized run: one terrain, 4 trials per leg, fewer logs, a coarser lattice (2 m,
    /// 8 headings).
    pub fn quick(seed: u64) -> Self {
        let full = Self::full(seed);
        Self {
            terrains: 1,
            trials_per_leg: 4,
            hazard_trials: 4,
            log_episodes: 60,
            log_steps: 250,
            planning: OffroadPlanning {
                spacing_m: 2.0,
                headings: 8,
                max_iterations: 20,
                ..full.planning.clone()
            },
            ..full
        }
    }
}

/// Why the experiment stopped (docs/design.md §6).
#[derive(Debug, Error)]
pub enum OffroadError {
    /// The settings are unusable.
    #[error("offroad settings: {0}")]
    Settings(String),
    /// The terrain could not be built.
    #[error("terrain: {0}")]
    Terrain(#[from] causalnav_core::terrain::MapError),
    /// Logging failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// Planning failed.
    #[error(transparent)]
    Planning(#[from] PlanningError),
    /// Writing the outputs failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// The six model-based methods: (method, estimator, MOReL?), as in `mass` (§3.4, §4.5).
pub const METHODS: [(Method, EstimatorKind, bool); 6] = crate::mass::experiment::MODEL_BASED;

/// One closed-loop drive of one leg (docs/design.md §6 `offroad`).
#[derive(Debug, Clone, PartialEq)]
pub struct LegRun {
    /// Reached the waypoint.
    pub success: bool,
    /// Why not, when not (None with success, or a timeout when neither).
    pub failure: Option<Failure>,
    /// Seconds driven.
    pub time_s: f64,
    /// Mean |pitch| over the drive, degrees.
    pub mean_abs_pitch_deg: f64,
    /// Largest tilt, degrees.
    pub max_tilt_deg: f64,
    /// Share of steps with the fastest speed command.
    pub fast_share: f64,
    /// The path (x, y) per control step.
    pub path: Vec<[f64; 2]>,
}

/// A controller: state (x, y, heading, v) and slope to an action index (§6).
pub type Controller<'a> = dyn Fn(&[f64; 4], f64, &mut StdRng) -> usize + Sync + 'a;

/// Drive leg `from → to` once with `controller`; trial `trial`'s noise is stream
/// `(seed, 51, trial)`, the same for every controller (common random numbers).
#[allow(clippy::too_many_arguments)]
pub fn drive_leg(
    terrain: &Terrain,
    ground: &GroundShape,
    s: &OffroadSettings,
    from: [f64; 2],
    to: [f64; 2],
    seed: u64,
    trial: u64,
    controller: &Controller<'_>,
) -> Result<LegRun, OffroadError> {
    let mut rng = stream_rng(seed, 51, trial);
    let mut ctl_rng = stream_rng(seed, 52, trial);
    let n = |sd: f64, rng: &mut StdRng| Normal::new(0.0, sd).map_or(0.0, |d| d.sample(rng));
    let heading = (to[1] - from[1]).atan2(to[0] - from[0]) + n(s.start_noise[1], &mut rng);
    let start = [
        from[0] + n(s.start_noise[0], &mut rng),
        from[1] + n(s.start_noise[0], &mut rng),
        heading,
    ];
    let mut drive = Drive::start(terrain, ground, &s.rules, start).map_err(LogError::from)?;
    let dt = s.rules.vehicle.control_period;
    let max_steps = (s.max_time_s / dt).round() as usize;
    let fastest = s.rules.speeds.len() - 1;
    let (mut pitch_sum, mut max_tilt, mut fast) = (0.0, 0.0f64, 0usize);
    let mut path = Vec::with_capacity(max_steps / 4);
    let mut out = LegRun {
        success: false,
        failure: None,
        time_s: 0.0,
        mean_abs_pitch_deg: f64::NAN,
        max_tilt_deg: f64::NAN,
        fast_share: f64::NAN,
        path: Vec::new(),
    };
    let mut steps = 0usize;
    loop {
        let st = state_vector(&drive.body());
        path.push([st[0], st[1]]);
        if (st[0] - to[0]).hypot(st[1] - to[1]) <= s.planning.goal_radius_m {
            out.success = true;
            break;
        }
        if steps >= max_steps {
            break;
        }
        let Some(slope) = slope_at(terrain, st[0], st[1]) else {
            out.failure = Some(Failure::OffMap);
            break;
        };
        let a = controller(&st, slope, &mut ctl_rng);
        fast += usize::from(a / s.rules.turn_rates.len() == fastest);
        let step = drive.step(a, &mut rng);
        steps += 1;
        pitch_sum += step.body.pitch.abs();
        max_tilt = max_tilt.max(step.body.tilt);
        if let Some(f) = step.failure {
            out.failure = Some(f);
            path.push([step.body.x, step.body.y]);
            break;
        }
    }
    out.time_s = steps as f64 * dt;
    out.mean_abs_pitch_deg = (pitch_sum / steps.max(1) as f64).to_degrees();
    out.max_tilt_deg = max_tilt.to_degrees();
    out.fast_share = fast as f64 / steps.max(1) as f64;
    out.path = path;
    Ok(out)
}

/// Straight at the waypoint at speed index `speed` (turning when the heading error passes
/// 0.15 rad): the direct route, the hazard check's controller.
pub fn direct_controller(
    rules: &FieldRules,
    to: [f64; 2],
    speed: usize,
) -> impl Fn(&[f64; 4], f64, &mut StdRng) -> usize + Sync + '_ {
    move |st, _, _| {
        let err = angle_diff((to[1] - st[1]).atan2(to[0] - st[0]), st[2]);
        let turn = if err > 0.15 {
            rules.turn_rates.len() - 1
        } else if err < -0.15 {
            0
        } else {
            rules.turn_rates.len() / 2
        };
        rules.action_index(speed, turn)
    }
}

/// One terrain's work: logs, hazard check, plans and trials.
struct TerrainOutcome {
    trials: Vec<TrialRecord>,
    hazard: Vec<HazardRecord>,
    paths: Vec<PathRecord>,
    logs: LogSummary,
    plans: Vec<PlanRecord>,
}

/// How one plan ended (`plans.json`; docs/design.md §4.10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// Terrain seed.
    pub terrain: u64,
    /// Leg index (0 = S→A).
    pub leg: usize,
    /// Method label.
    pub method: String,
    /// How policy iteration ended.
    pub termination: String,
    /// Iterations.
    pub iterations: usize,
    /// Supporting states.
    pub support: usize,
    /// Share of supporting states at a HALT row (MOReL).
    pub halted_share: f64,
    /// Mean transition mass leaving the support under the policy.
    pub mean_out_mass: f64,
    /// The learned failure probability where the hazard is and where it is not (§3.6).
    pub failure: FailureDiagnostics,
}

/// Leg labels, as the paper's waypoints (docs/design.md §6).
pub const LEG_LABELS: [&str; 3] = ["A", "B", "C"];

/// The label of leg `k` (A, B, C, then D4, D5, …).
pub fn leg_label(k: usize) -> String {
    LEG_LABELS
        .get(k)
        .map_or_else(|| format!("D{k}"), |s| (*s).to_string())
}

fn run_terrain(
    s: &OffroadSettings,
    t: usize,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<TerrainOutcome, OffroadError> {
    let seed = s.seed.wrapping_add(t as u64);
    let terrain = Terrain::generate(&s.terrain, seed)?;
    let ground = GroundShape::of(&terrain.map);
    let map_name = format!("offroad-{seed}");
    progress(&format!("terrain {seed}: logging"));
    let (data, logs) = log_operator(
        &terrain,
        &ground,
        &s.rules,
        &s.operator,
        &map_name,
        s.log_episodes,
        s.log_steps,
        seed.wrapping_add(7777),
    )?;
    let data = Arc::new(data);
    let legs = terrain.legs();
    let mut out = TerrainOutcome {
        trials: Vec::new(),
        hazard: Vec::new(),
        paths: Vec::new(),
        logs,
        plans: Vec::new(),
    };
    let ids: Vec<u64> = (0..s.trials_per_leg as u64).collect();
    let hazard_ids: Vec<u64> = (0..s.hazard_trials as u64).collect();
    for (leg, &(from, to)) in legs.iter().enumerate() {
        progress(&format!(
            "terrain {seed}, leg {}: hazard check",
            leg_label(leg)
        ));
        let fastest = s.rules.speeds.len() - 1;
        let op = s.operator.clone();
        let operator = |st: &[f64; 4], _: f64, rng: &mut StdRng| {
            draw(
                &operator_distribution(&op, &s.rules, &terrain, *st, to, Mode::Avoid),
                rng,
            )
        };
        let fast = direct_controller(&s.rules, to, fastest);
        let slow = direct_controller(&s.rules, to, 0);
        let checks: [(&str, &Controller<'_>); 3] = [
            ("direct_fast", &fast),
            ("direct_slow", &slow),
            ("operator", &operator),
        ];
        for (name, ctl) in checks {
            let runs: Vec<LegRun> = hazard_ids
                .par_iter()
                .map(|&i| drive_leg(&terrain, &ground, s, from, to, seed, i, ctl))
                .collect::<Result<_, _>>()?;
            for (i, r) in runs.iter().enumerate() {
                out.hazard.push(HazardRecord::new(seed, leg, name, i, r));
            }
        }
        for (method, kind, morel) in METHODS {
            progress(&format!(
                "terrain {seed}, leg {}: {}",
                leg_label(leg),
                method.label()
            ));
            let p = plan_leg(&data, &terrain.map, kind, morel, from, to, &s.planning)?;
            out.plans.push(PlanRecord {
                terrain: seed,
                leg,
                method: method.label().into(),
                termination: format!("{:?}", p.termination),
                iterations: p.iterations,
                support: p.support,
                halted_share: p.halted as f64 / p.support.max(1) as f64,
                mean_out_mass: p.mean_out_mass,
                failure: p.failure.clone(),
            });
            // A failed query (a state the policy cannot answer) crawls straight on.
            let fallback = s.rules.action_index(0, s.rules.turn_rates.len() / 2);
            let policy = |st: &[f64; 4], slope: f64, _: &mut StdRng| {
                p.policy.action(st, &[slope]).map_or(fallback, |a| a.action)
            };
            let runs: Vec<LegRun> = ids
                .par_iter()
                .map(|&i| drive_leg(&terrain, &ground, s, from, to, seed, i, &policy))
                .collect::<Result<_, _>>()?;
            for (i, r) in runs.iter().enumerate() {
                out.trials
                    .push(TrialRecord::new(seed, leg, method.label(), i, r));
                if t == 0 && i < 3 {
                    out.paths.push(PathRecord {
                        leg,
                        method: method.label().into(),
                        success: r.success,
                        path: r.path.clone(),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// What a run produced (docs/design.md §6).
#[derive(Debug)]
pub struct OffroadOutcome {
    /// Every trial.
    pub trials: Vec<TrialRecord>,
    /// The hazard check's drives.
    pub hazard: Vec<HazardRecord>,
    /// The aggregated table.
    pub table: OffroadTable,
    /// Per terrain: what the logs contain.
    pub logs: Vec<LogSummary>,
    /// Per plan: how it ended.
    pub plans: Vec<PlanRecord>,
}

/// Run the experiment and write its outputs into `out` (docs/design.md §6); `progress(what)`
/// reports each stage.
pub fn run(
    s: &OffroadSettings,
    out: &Path,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<OffroadOutcome, OffroadError> {
    if s.terrains == 0 || s.trials_per_leg == 0 || s.terrain.waypoints.len() < 2 {
        return Err(OffroadError::Settings(
            "need a terrain, a trial and at least two waypoints".into(),
        ));
    }
    if s.rules.speeds.is_empty() || s.rules.turn_rates.is_empty() {
        return Err(OffroadError::Settings("need speeds and turn rates".into()));
    }
    std::fs::create_dir_all(out).map_err(|source| OffroadError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let mut trials = Vec::new();
    let mut hazard = Vec::new();
    let mut paths = Vec::new();
    let mut logs = Vec::new();
    let mut plans = Vec::new();
    let mut first_terrain = None;
    for t in 0..s.terrains {
        let o = run_terrain(s, t, progress)?;
        trials.extend(o.trials);
        hazard.extend(o.hazard);
        paths.extend(o.paths);
        logs.push(o.logs);
        plans.extend(o.plans);
        if t == 0 {
            first_terrain = Some(Terrain::generate(&s.terrain, s.seed)?);
        }
        // Partial results survive an interrupted run.
        let csv = out.join("trials.csv");
        write_csv(&csv, &trials).map_err(|source| OffroadError::Io { path: csv, source })?;
    }
    let terrain = first_terrain.ok_or_else(|| OffroadError::Settings("no terrain".into()))?;
    let table = write_outputs(out, s, &terrain, &trials, &hazard, &paths, &logs, &plans)?;
    Ok(OffroadOutcome {
        trials,
        hazard,
        table,
        logs,
        plans,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_direct_route_at_a_crawl_reaches_the_waypoint_on_flat_ground() {
        // No mounds, no hills: the direct controller must arrive, and the trial must say so.
        let mut s = OffroadSettings::quick(1);
        s.terrain.gentle_hills = 0;
        s.terrain.mound_height_m = 0.0;
        s.terrain.bump_amplitude_m = 0.0;
        let terrain = Terrain::generate(&s.terrain, 1).unwrap();
        let ground = GroundShape::of(&terrain.map);
        let (from, to) = terrain.legs()[0];
        let ctl = direct_controller(&s.rules, to, 0);
        let r = drive_leg(&terrain, &ground, &s, from, to, 1, 0, &ctl).unwrap();
        assert!(r.success, "{:?}", r.failure);
        assert!(r.failure.is_none());
        assert!(
            r.mean_abs_pitch_deg < 1.0,
            "flat ground, pitch {}",
            r.mean_abs_pitch_deg
        );
        let dist = (to[0] - from[0]).hypot(to[1] - from[1]);
        // At 0.5 m/s the time is about the distance over the speed.
        assert!(
            r.time_s > dist / 0.6 && r.time_s < dist / 0.35,
            "time {}",
            r.time_s
        );
        assert_eq!(r.fast_share, 0.0);
    }

    #[test]
    fn leg_labels_follow_the_paper() {
        assert_eq!(leg_label(0), "A");
        assert_eq!(leg_label(2), "C");
        assert_eq!(leg_label(3), "D3");
    }
}
