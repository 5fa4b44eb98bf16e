//! `causalnav-experiment`: the paper's experiments in-process (docs/design.md §6). A binary of its
//! own so that the server does not link the physics engine; `causalnav experiment …` runs it.
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

/// Run one of the paper's experiments in-process (docs/design.md §6).
#[derive(Debug, Parser)]
#[command(name = "causalnav-experiment", version, about)]
struct Cli {
    #[command(subcommand)]
    which: ExperimentCommand,
}

#[derive(Debug, Subcommand)]
enum ExperimentCommand {
    /// The race-track proof-of-concept: reward against ice coverage per estimator.
    RaceTrack {
        /// CI-sized run (one environment per ice level, 4 trials × 1500 steps, coarser support;
        /// with --study, the CI-sized study).
        #[arg(long)]
        quick: bool,
        /// The overlap study: veto probabilities 1, 0.9, 0.7; propensity on the feature, on
        /// state and feature, and logged; five terrains per ice level; CIs over terrains
        /// (docs/experiments/race-track.md, "Overlap study").
        #[arg(long)]
        study: bool,
        /// Veto probabilities of the safety controller, comma-separated, each in [0, 1].
        #[arg(long, value_delimiter = ',')]
        p_veto: Option<Vec<f64>>,
        /// Propensity models for IPW and DR, comma-separated.
        #[arg(long, value_enum, value_delimiter = ',')]
        propensity: Option<Vec<PropensityArg>>,
        /// Terrain layouts per ice level.
        #[arg(long)]
        terrains: Option<usize>,
        /// Master seed for terrains, logs and trials.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory for the CSV, SVG and table files.
        #[arg(long, default_value = "results/race-track")]
        out: PathBuf,
        /// The planner's evaluation; each has its own discount (chain 0.97, collocation 0.7,
        /// docs/experiments/race-track.md).
        #[arg(long, value_enum, default_value = "chain")]
        evaluation: EvaluationArg,
    },
    /// The physics-engine table (paper Table I): chassis mass as the feature, eight methods.
    Mass(MassArgs),
    /// The field test (paper Table II): a rapier3d vehicle on generated hills, the map's slope
    /// as the feature, six methods, three waypoint legs.
    Offroad(OffroadArgs),
}

#[derive(Debug, clap::Args)]
struct OffroadArgs {
    /// CI-sized run (one terrain, 4 trials per leg and method, coarser lattice).
    #[arg(long)]
    quick: bool,
    /// Root seed (the first terrain's seed).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/offroad")]
    out: PathBuf,
    /// Terrain seeds (overrides the preset's count).
    #[arg(long)]
    terrains: Option<usize>,
    /// Trials per leg, method and terrain (overrides the preset).
    #[arg(long)]
    trials: Option<usize>,
}

#[derive(Debug, clap::Args)]
struct MassArgs {
    /// CI-sized run (one replicate, 4 trials per cell, small datasets).
    #[arg(long)]
    quick: bool,
    /// Root seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/mass")]
    out: PathBuf,
    /// Override the planners' discount γ (sensitivity studies; the default is documented).
    #[arg(long)]
    gamma: Option<f64>,
    /// Override the planners' ridge λ (collocation only).
    #[arg(long)]
    lambda: Option<f64>,
    /// The planners' evaluation (docs/experiments/mass.md).
    #[arg(long, value_enum, default_value = "chain")]
    evaluation: EvaluationArg,
}

/// Where IPW and DR take the propensity from (docs/design.md §3.3).
#[derive(Debug, Clone, Copy, ValueEnum)]
enum PropensityArg {
    /// Estimated on the feature (the paper).
    Feature,
    /// Estimated on state and feature.
    StateFeature,
    /// The logged behaviour propensity, exact.
    Logged,
}

impl From<PropensityArg> for causalnav_sim::race::PropensityModel {
    fn from(p: PropensityArg) -> Self {
        match p {
            PropensityArg::Feature => Self::Feature,
            PropensityArg::StateFeature => Self::StateFeature,
            PropensityArg::Logged => Self::Logged,
        }
    }
}

/// The planner's evaluation (docs/design.md §4.3, §4.8).
#[derive(Debug, Clone, Copy, ValueEnum)]
enum EvaluationArg {
    /// The monotone moment-matched Markov chain (the planner's default).
    Chain,
    /// The paper's kernel collocation (the published experiment tables before the chain).
    Collocation,
}

impl From<EvaluationArg> for causalnav_core::plan::Evaluation {
    fn from(e: EvaluationArg) -> Self {
        match e {
            EvaluationArg::Chain => Self::Chain,
            EvaluationArg::Collocation => Self::Collocation,
        }
    }
}

fn main() -> ExitCode {
    match Cli::parse().which {
        ExperimentCommand::Mass(a) => run_mass(&a),
        ExperimentCommand::Offroad(a) => run_offroad(&a),
        ExperimentCommand::RaceTrack {
            quick,
            study,
            seed,
            out,
            evaluation,
            p_veto,
            propensity,
            terrains,
        } => match race_track(
            quick, study, seed, &out, evaluation, p_veto, propensity, terrains,
        ) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("experiment race-track failed: {e}");
                ExitCode::FAILURE
            }
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn race_track(
    quick: bool,
    study: bool,
    seed: u64,
    out: &std::path::Path,
    evaluation: EvaluationArg,
    p_veto: Option<Vec<f64>>,
    propensity: Option<Vec<PropensityArg>>,
    terrains: Option<usize>,
) -> Result<(), causalnav_sim::race::RaceError> {
    use causalnav_sim::race::{race_track_command, RaceOptions, RacePreset};
    let preset = match (study, quick) {
        (false, false) => RacePreset::Full,
        (false, true) => RacePreset::Quick,
        (true, false) => RacePreset::Study,
        (true, true) => RacePreset::StudyQuick,
    };
    let options = RaceOptions {
        seed,
        evaluation: evaluation.into(),
        p_veto,
        propensity: propensity.map(|v| v.into_iter().map(Into::into).collect()),
        terrains,
    };
    race_track_command(preset, &options, out).map(|_| ())
}

fn run_mass(a: &MassArgs) -> ExitCode {
    use causalnav_sim::mass::experiment::{run, MassSettings};
    let mut settings = if a.quick {
        MassSettings::quick_with(a.seed, a.evaluation.into())
    } else {
        MassSettings::full_with(a.seed, a.evaluation.into())
    };
    if let Some(gamma) = a.gamma {
        settings.planning.set_gamma(gamma);
    }
    if let Some(lambda) = a.lambda {
        settings.planning.lambda = lambda;
    }
    let bar = indicatif::ProgressBar::new(1);
    let progress = |done: usize, total: usize, what: &str| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(what.to_string());
    };
    match run(&settings, &a.out, &progress) {
        Ok(outcome) => {
            bar.finish_and_clear();
            println!("{}", outcome.table.markdown());
            println!("outputs in {}", a.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            bar.abandon();
            eprintln!("experiment mass: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_offroad(a: &OffroadArgs) -> ExitCode {
    use causalnav_sim::offroad::experiment::{run, OffroadSettings};
    let mut settings = if a.quick {
        OffroadSettings::quick(a.seed)
    } else {
        OffroadSettings::full(a.seed)
    };
    if let Some(t) = a.terrains {
        settings.terrains = t;
    }
    if let Some(t) = a.trials {
        settings.trials_per_leg = t;
    }
    let started = std::time::Instant::now();
    let progress = |what: &str| {
        eprintln!("[{:>6.1} s] {what}", started.elapsed().as_secs_f64());
    };
    match run(&settings, &a.out, &progress) {
        Ok(outcome) => {
            println!("{}", outcome.table.markdown());
            println!("outputs in {}", a.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("experiment offroad: {e}");
            ExitCode::FAILURE
        }
    }
}
