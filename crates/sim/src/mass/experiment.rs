//! `causalnav experiment mass`: the paper's Table I in a rapier3d car (docs/design.md §6).
//!
//! Per replicate: pooled operator logs at the four masses; per mass: the six planners
//! (Regression/IPW/DR × plain/MOReL, sharing supporting states and kernel), fitted Q iteration,
//! behaviour cloning, the uniformly random policy R^rand and the ground-truth-model planner R*
//! (moments from a large randomised dataset at that mass). Every policy is evaluated on the same
//! seeded starts and noise streams (common random numbers), and scored
//! `(R^π − R^rand)/(R* − R^rand)` with the replicate-and-mass means of R^rand and R*.
use super::baselines::{
    BaselineError, BehaviourCloning, CloningSettings, FittedQ, FittedQSettings,
};
use super::behaviour::{
    log_operator, log_randomised, stream_rng, LogError, OperatorSettings, World,
};
use super::course::TrackState;
use super::planning::{plan_for_mass, Planned, PlanningError, PlanningSettings};
use super::report::{write_csv, Method, ScoreTable, TrialRecord};
use causalnav_core::estimate::EstimatorKind;
use causalnav_core::plan::Evaluation;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

/// Everything the experiment is run with (all of it is written to `settings.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MassSettings {
    /// Chassis masses, kg (the table's rows).
    pub masses: Vec<f64>,
    /// Evaluation episodes per (mass, method) cell, split evenly over the replicates.
    pub trials: usize,
    /// Independent logged datasets (and re-planned policies); trial i uses replicate i mod R.
    pub replicates: usize,
    /// Operator episodes logged per mass (per replicate).
    pub log_episodes: usize,
    /// Longest logged episode, control steps.
    pub log_steps: usize,
    /// Evaluation episode length, control steps.
    pub eval_steps: usize,
    /// Rows of the randomised dataset per mass (for R*).
    pub randomised_rows: usize,
    /// Random actions per randomised burst.
    pub randomised_burst: usize,
    /// Heading-error range of the randomised starts, rad.
    pub randomised_max_psi: f64,
    /// Speed range of the randomised starts, m/s.
    pub randomised_max_speed: f64,
    /// The world (course, actions, noise, car).
    pub world: World,
    /// The operator and its safety rule.
    pub operator: OperatorSettings,
    /// Fitted Q iteration.
    pub fitted_q: FittedQSettings,
    /// Behaviour cloning.
    pub cloning: CloningSettings,
    /// The model-based planners and R*.
    pub planning: PlanningSettings,
    /// Root seed.
    pub seed: u64,
}

impl MassSettings {
    /// The full run on the chain evaluation: 50 trials per cell over 5 replicates.
    pub fn full(seed: u64) -> Self {
        Self::full_with(seed, Evaluation::Chain)
    }

    /// The full run on `evaluation`, each with its own support (chain: 16³ supporting states,
    /// the resolution at which its R* drives; collocation: the published 10³,
    /// docs/experiments/mass.md).
    pub fn full_with(seed: u64, evaluation: Evaluation) -> Self {
        let world = World::standard();
        let support_n = match evaluation {
            Evaluation::Chain => 4096,
            Evaluation::Collocation => 1000,
        };
        let planning = PlanningSettings::standard(&world.course, support_n, evaluation);
        Self {
            // γ^t shrinks the last backup's change by 0.975^1000 ≈ 1e-11, so the 1e-4 stop
            // ends the iteration, not the cap (300 backups at γ = 0.975 were not enough).
            fitted_q: FittedQSettings {
                gamma: planning.gamma,
                max_iterations: 1000,
                ..FittedQSettings::default()
            },
            planning,
            masses: vec![15.0, 20.0, 25.0, 30.0],
            trials: 50,
            replicates: 5,
            log_episodes: 40,
            log_steps: 300,
            eval_steps: 300,
            randomised_rows: 24_000,
            randomised_burst: 8,
            randomised_max_psi: 0.8,
            randomised_max_speed: 12.0,
            world,
            operator: OperatorSettings::default(),
            cloning: CloningSettings::default(),
            seed,
        }
    }

    /// A CI-sized run on the chain evaluation: one replicate, few trials, small datasets.
    pub fn quick(seed: u64) -> Self {
        Self::quick_with(seed, Evaluation::Chain)
    }

    /// A CI-sized run on `evaluation`. The chain keeps the full run's 16³ support and needs
    /// 12 000 randomised rows for R* to drive at every mass; collocation keeps the published
    /// 7³ support and 4 000 rows.
    pub fn quick_with(seed: u64, evaluation: Evaluation) -> Self {
        let full = Self::full_with(seed, evaluation);
        let (support_n, randomised_rows) = match evaluation {
            Evaluation::Chain => (4096, 12_000),
            Evaluation::Collocation => (343, 4_000),
        };
        Self {
            planning: PlanningSettings::standard(&full.world.course, support_n, evaluation),
            trials: 4,
            replicates: 1,
            log_episodes: 10,
            log_steps: 200,
            eval_steps: 200,
            randomised_rows,
            ..full
        }
    }
}

/// Why the experiment stopped.
#[derive(Debug, Error)]
pub enum ExperimentError {
    /// The settings are unusable.
    #[error("experiment settings: {0}")]
    Settings(String),
    /// Logging failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// A baseline failed.
    #[error(transparent)]
    Baseline(#[from] BaselineError),
    /// A planner failed.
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

/// The outcome of one evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    /// Cumulative reward.
    pub reward: f64,
    /// Crashed before the end.
    pub crashed: bool,
    /// Steps driven.
    pub steps: usize,
    /// Mean forward speed.
    pub mean_speed: f64,
}

/// A policy under evaluation: state and mass to an action index, with its own random stream
/// (used only by the random policy).
pub type PolicyFn<'a> = dyn Fn(&TrackState, f64, &mut rand::rngs::StdRng) -> usize + Sync + 'a;

/// Drive `trials` episodes at `mass`; trial t starts and is perturbed by the streams
/// `(seed, 7, trial_ids[t])`, the same for every policy.
pub fn evaluate(
    world: &World,
    mass: f64,
    steps: usize,
    seed: u64,
    trial_ids: &[usize],
    policy: &PolicyFn<'_>,
) -> Result<Vec<Episode>, ExperimentError> {
    trial_ids
        .par_iter()
        .map(|&trial| {
            let mut noise_rng = stream_rng(seed, 7, trial as u64);
            let mut policy_rng = stream_rng(seed, 8, trial as u64);
            let (start, phi) = world.start_state(&mut noise_rng);
            let mut env = world
                .env(mass, start, phi)
                .map_err(|e| ExperimentError::Log(LogError::Vehicle(e)))?;
            let (mut reward, mut speed_sum, mut n) = (0.0, 0.0, 0);
            let mut crashed = false;
            for _ in 0..steps {
                let s = env.state();
                let a = policy(&s, mass, &mut policy_rng);
                let o = env.step(a, &mut noise_rng);
                reward += o.reward;
                speed_sum += o.next.v;
                n += 1;
                if o.crashed {
                    crashed = true;
                    break;
                }
            }
            Ok(Episode {
                reward,
                crashed,
                steps: n,
                mean_speed: if n > 0 { speed_sum / n as f64 } else { 0.0 },
            })
        })
        .collect()
}

/// The uniformly random policy of R^rand.
pub fn random_policy(
    actions: usize,
) -> impl Fn(&TrackState, f64, &mut rand::rngs::StdRng) -> usize + Sync {
    move |_, _, rng| rng.random_range(0..actions.max(1))
}

/// Write `text` to `dir/name`.
pub fn write_text(dir: &Path, name: &str, text: &str) -> Result<(), ExperimentError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| ExperimentError::Io { path, source })
}

/// Score the records of one (replicate, mass): fill `score` from that block's R^rand and R*.
pub fn normalise(records: &mut [TrialRecord]) {
    let mean_of = |rs: &[TrialRecord], m: &str| {
        let v: Vec<f64> = rs
            .iter()
            .filter(|r| r.method == m)
            .map(|r| r.reward)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let rand = mean_of(records, RANDOM);
    let star = mean_of(records, GROUND_TRUTH);
    for r in records.iter_mut() {
        r.score = if r.method == RANDOM || r.method == GROUND_TRUTH {
            f64::NAN
        } else {
            (r.reward - rand) / (star - rand)
        };
    }
}

/// Method label of the uniformly random policy's rows.
pub const RANDOM: &str = "random";
/// Method label of the ground-truth-model planner's rows.
pub const GROUND_TRUTH: &str = "ground_truth";

/// Rows for one policy's episodes.
fn records(
    replicate: usize,
    mass: f64,
    method: &str,
    trial_ids: &[usize],
    eps: &[Episode],
) -> Vec<TrialRecord> {
    trial_ids
        .iter()
        .zip(eps)
        .map(|(&trial, e)| TrialRecord {
            replicate,
            trial,
            mass,
            method: method.to_string(),
            reward: e.reward,
            score: f64::NAN,
            crashed: e.crashed,
            steps: e.steps,
            mean_speed: e.mean_speed,
        })
        .collect()
}

/// The model-free rows (Q-learning, IL) and the normaliser rows (random) of one replicate.
pub fn model_free_rows(
    s: &MassSettings,
    replicate: usize,
    data: &causalnav_core::estimate::Dataset,
    trial_ids: &[usize],
    mass: f64,
) -> Result<Vec<TrialRecord>, ExperimentError> {
    let course = s.world.course.clone();
    let fq = FittedQ::fit(data, &s.fitted_q, &|next: &[f64]| {
        course.is_crash_state(next)
    })?;
    let bc = BehaviourCloning::fit(data, &s.cloning)?;
    let mut out = Vec::new();
    let q_policy = |st: &TrackState, m: f64, _: &mut rand::rngs::StdRng| {
        // Dimensions match the dataset's schema by construction; fall back to coasting otherwise.
        fq.action(&st.to_vec(), &[m]).unwrap_or(COAST)
    };
    let eps = evaluate(&s.world, mass, s.eval_steps, s.seed, trial_ids, &q_policy)?;
    out.extend(records(
        replicate,
        mass,
        Method::QLearning.label(),
        trial_ids,
        &eps,
    ));
    let il_policy = |st: &TrackState, m: f64, _: &mut rand::rngs::StdRng| {
        bc.action(&st.to_vec(), &[m]).unwrap_or(COAST)
    };
    let eps = evaluate(&s.world, mass, s.eval_steps, s.seed, trial_ids, &il_policy)?;
    out.extend(records(
        replicate,
        mass,
        Method::Imitation.label(),
        trial_ids,
        &eps,
    ));
    let rnd = random_policy(s.world.grid.len());
    let eps = evaluate(&s.world, mass, s.eval_steps, s.seed, trial_ids, &rnd)?;
    out.extend(records(replicate, mass, RANDOM, trial_ids, &eps));
    Ok(out)
}

/// Index of the (coast, straight) command in the standard grid: throttle 0 is the middle block
/// of five, steer 0 its middle entry.
const COAST: usize = 7;

/// Trial ids of replicate `r` among `trials` split over `replicates`.
pub fn trial_ids(trials: usize, replicates: usize, r: usize) -> Vec<usize> {
    (0..trials).filter(|t| t % replicates.max(1) == r).collect()
}

/// The operator logs of replicate `r`, pooled over the masses.
pub fn operator_logs(
    s: &MassSettings,
    r: usize,
) -> Result<causalnav_core::estimate::Dataset, ExperimentError> {
    let op = s.world.operator(s.operator.clone());
    Ok(log_operator(
        &s.world,
        &op,
        &s.masses,
        s.log_episodes,
        s.log_steps,
        s.seed.wrapping_add(1000 * r as u64 + 1),
    )?)
}

/// The randomised dataset at `mass` of replicate `r`.
pub fn randomised_logs(
    s: &MassSettings,
    r: usize,
    mass: f64,
) -> Result<causalnav_core::estimate::Dataset, ExperimentError> {
    Ok(log_randomised(
        &s.world,
        mass,
        s.randomised_rows,
        s.randomised_burst,
        s.randomised_max_psi,
        s.randomised_max_speed,
        s.seed.wrapping_add(1000 * r as u64 + 2),
    )?)
}

/// Write the CSV, the table (markdown) and the SVG chart into `dir`.
pub fn write_outputs(
    dir: &Path,
    s: &MassSettings,
    records: &[TrialRecord],
) -> Result<ScoreTable, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let csv = dir.join("trials.csv");
    write_csv(&csv, records).map_err(|source| ExperimentError::Io { path: csv, source })?;
    let table = ScoreTable::from_records(&s.masses, records);
    let settings =
        serde_json::to_string_pretty(s).map_err(|e| ExperimentError::Settings(e.to_string()))?;
    write_text(dir, "settings.json", &settings)?;
    write_text(
        dir,
        "table.md",
        &format!(
            "{}\nCrash rate:\n\n{}",
            table.markdown(),
            table.crash_markdown()
        ),
    )?;
    write_text(dir, "scores.svg", &table.svg())?;
    Ok(table)
}

/// What a run produced.
#[derive(Debug)]
pub struct MassOutcome {
    /// Every trial.
    pub records: Vec<TrialRecord>,
    /// The aggregated table.
    pub table: ScoreTable,
    /// Per (replicate, mass, method): how policy iteration ended, for the report.
    pub plans: Vec<PlanRecord>,
}

/// How one planner's policy iteration ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRecord {
    /// Replicate.
    pub replicate: usize,
    /// Mass, kg.
    pub mass: f64,
    /// Method label (or `ground_truth`).
    pub method: String,
    /// `PolicyStable`, `MaxIterations`, `UnstableEvaluation` or `Cancelled`.
    pub termination: String,
    /// Iterations run.
    pub iterations: usize,
    /// RMS of one step's displacement over the kernel lengthscale per dimension (d, ψ, v).
    pub step_over_lengthscale: Vec<f64>,
    /// Share of the on-road supporting states that the policy halts at (MOReL, §4.5).
    pub halted_share: f64,
    /// Share of the on-road supporting states where the logs are thin: fewer than n_min logged
    /// transitions of any action within the known test's ε (MOReL only).
    #[serde(default)]
    pub thin_share: f64,
    /// Share of the halted states that are thin (MOReL with halts only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub halted_where_thin: Option<f64>,
    /// The chain's diagnostics under the policy; absent under collocation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chain: Option<ChainRecord>,
}

/// The chain's diagnostics kept in `plans.json` (from [`causalnav_core::plan::ChainDiagnostics`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainRecord {
    /// Mean control steps an action is held per transition.
    pub mean_hold: f64,
    /// Largest hold.
    pub max_hold: u32,
    /// Mean transition mass that leaves the support (absorbed at `out_value`).
    pub mean_out_mass: f64,
    /// Stored entries per row of the evaluated matrix.
    pub nonzeros_per_row: f64,
    /// Value of the out column.
    pub out_value: f64,
}

impl From<&causalnav_core::plan::ChainDiagnostics> for ChainRecord {
    fn from(c: &causalnav_core::plan::ChainDiagnostics) -> Self {
        Self {
            mean_hold: c.mean_hold,
            max_hold: c.max_hold,
            mean_out_mass: c.mean_out_mass,
            nonzeros_per_row: c.nonzeros_per_row,
            out_value: c.out_value,
        }
    }
}

/// The six model-based methods: (method, estimator, MOReL?).
pub const MODEL_BASED: [(Method, EstimatorKind, bool); 6] = [
    (Method::Regression, EstimatorKind::Regression, false),
    (Method::Ipw, EstimatorKind::Ipw, false),
    (Method::Dr, EstimatorKind::Dr, false),
    (Method::Morel, EstimatorKind::Regression, true),
    (Method::IpwMorel, EstimatorKind::Ipw, true),
    (Method::DrMorel, EstimatorKind::Dr, true),
];

fn planned_policy(
    p: &Planned,
) -> impl Fn(&TrackState, f64, &mut rand::rngs::StdRng) -> usize + Sync + '_ {
    move |st, m, _| {
        // A query error (non-finite state after a physics blow-up) falls back to coasting.
        p.policy
            .action(&st.to_vec(), &[m])
            .map(|a| a.action)
            .unwrap_or(COAST)
    }
}

/// Run the whole experiment and write its outputs into `out`; `progress(done, total, what)`.
pub fn run(
    s: &MassSettings,
    out: &Path,
    progress: &(dyn Fn(usize, usize, &str) + Sync),
) -> Result<MassOutcome, ExperimentError> {
    if s.masses.is_empty() || s.trials == 0 || s.replicates == 0 || s.replicates > s.trials {
        return Err(ExperimentError::Settings(
            "need at least one mass, trials ≥ replicates ≥ 1".into(),
        ));
    }
    let total = s.replicates * s.masses.len() * (MODEL_BASED.len() + 3);
    let mut done = 0;
    let mut all = Vec::new();
    let mut plans = Vec::new();
    let dt = s.world.vehicle.control_period;
    for r in 0..s.replicates {
        let ids = trial_ids(s.trials, s.replicates, r);
        let logs = Arc::new(operator_logs(s, r)?);
        for &mass in &s.masses {
            let mut block = Vec::new();
            let what = format!("replicate {r}, {mass} kg: ground truth");
            progress(done, total, &what);
            let rand_data = Arc::new(randomised_logs(s, r, mass)?);
            let gt = plan_for_mass(
                rand_data,
                s.planning.ground_truth_estimator,
                false,
                mass,
                &s.planning,
                &s.world.course,
                dt,
            )?;
            plans.push(plan_record(r, mass, GROUND_TRUTH, &gt));
            let eps = evaluate(
                &s.world,
                mass,
                s.eval_steps,
                s.seed,
                &ids,
                &planned_policy(&gt),
            )?;
            block.extend(records(r, mass, GROUND_TRUTH, &ids, &eps));
            done += 1;
            for (method, kind, morel) in MODEL_BASED {
                progress(
                    done,
                    total,
                    &format!("replicate {r}, {mass} kg: {}", method.label()),
                );
                let p = plan_for_mass(
                    logs.clone(),
                    kind,
                    morel,
                    mass,
                    &s.planning,
                    &s.world.course,
                    dt,
                )?;
                plans.push(plan_record(r, mass, method.label(), &p));
                let eps = evaluate(
                    &s.world,
                    mass,
                    s.eval_steps,
                    s.seed,
                    &ids,
                    &planned_policy(&p),
                )?;
                block.extend(records(r, mass, method.label(), &ids, &eps));
                done += 1;
            }
            progress(
                done,
                total,
                &format!("replicate {r}, {mass} kg: Q-learning, IL, random"),
            );
            block.extend(model_free_rows(s, r, &logs, &ids, mass)?);
            done += 2;
            normalise(&mut block);
            all.extend(block);
            // Partial results survive an interrupted full run.
            write_outputs(out, s, &all)?;
        }
    }
    progress(total, total, "done");
    let table = write_outputs(out, s, &all)?;
    let plans_json = serde_json::to_string_pretty(&plans)
        .map_err(|e| ExperimentError::Settings(e.to_string()))?;
    write_text(out, "plans.json", &plans_json)?;
    Ok(MassOutcome {
        records: all,
        table,
        plans,
    })
}

fn plan_record(replicate: usize, mass: f64, method: &str, p: &Planned) -> PlanRecord {
    PlanRecord {
        replicate,
        mass,
        method: method.to_string(),
        termination: format!("{:?}", p.termination),
        iterations: p.iterations,
        step_over_lengthscale: p.step_scale.rms.clone(),
        halted_share: p.halted as f64 / p.on_road.max(1) as f64,
        thin_share: p.thin as f64 / p.on_road.max(1) as f64,
        halted_where_thin: (p.halted > 0).then(|| p.halted_thin as f64 / p.halted as f64),
        chain: p.chain.as_ref().map(ChainRecord::from),
    }
}
