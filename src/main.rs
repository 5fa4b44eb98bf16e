//! The `causalnav` command line: `serve`, `query`, `loadtest` (docs/design.md §5) and `bench` (§7).
use causalnav::api::client::{run_loadtest, run_query, LoadtestArgs, QueryArgs};
use causalnav::api::serve::{self, ServeConfig};
use causalnav::bench::estimate::{run as run_estimate_bench, EstimateBenchOptions};
use causalnav::estimate::EstimatorKind;
use clap::{Parser, Subcommand, ValueEnum};
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

/// causalnav: de-biased motion models and diffusion-MDP planning.
#[derive(Debug, Parser)]
#[command(name = "causalnav", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the service: REST and gRPC over one store.
    Serve(Box<ServeConfig>),
    /// Ask a running server for one action (gRPC `GetAction`) and print it as JSON.
    Query(QueryArgs),
    /// Drive GetAction, GetActions or StreamActions at a fixed concurrency; print JSON figures.
    Loadtest(LoadtestArgs),
    /// Machine-readable benchmarks (JSON on stdout, docs/design.md §7).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Run one of the paper's experiments in-process (docs/design.md §6).
    Experiment {
        #[command(subcommand)]
        which: ExperimentCommand,
    },
}

#[derive(Debug, Subcommand)]
enum ExperimentCommand {
    /// The race-track proof-of-concept: reward against ice coverage per estimator.
    RaceTrack {
        /// CI-sized run (one environment per ice level, 4 trials × 1500 steps, coarser support).
        #[arg(long)]
        quick: bool,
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
    out: std::path::PathBuf,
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

/// The planner's evaluation (docs/design.md §4.3, §4.8).
#[derive(Debug, Clone, Copy, ValueEnum)]
enum EvaluationArg {
    /// The monotone moment-matched Markov chain (the planner's default).
    Chain,
    /// The paper's kernel collocation (the published experiment tables before the chain).
    Collocation,
}

impl From<EvaluationArg> for causalnav::plan::Evaluation {
    fn from(e: EvaluationArg) -> Self {
        match e {
            EvaluationArg::Chain => Self::Chain,
            EvaluationArg::Collocation => Self::Collocation,
        }
    }
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Full moment fields per estimator on synthetic confounded logs.
    Estimate(EstimateArgs),
    /// Planner: B assembly, LU vs plain faer LU, policy iteration, action() latency.
    Plan(PlanBenchArgs),
    /// NDJSON upload into a fresh SQLite file: transitions/s and peak memory.
    Upload(UploadBenchArgs),
}

#[derive(Debug, clap::Args)]
struct UploadBenchArgs {
    /// Transitions in the one upload.
    #[arg(long, default_value_t = 1_000_000)]
    rows: usize,
    /// Bytes per body chunk.
    #[arg(long, default_value_t = 64 * 1024)]
    chunk_bytes: usize,
    /// Seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum EstimatorArg {
    Regression,
    Ipw,
    Dr,
}

#[derive(Debug, clap::Args)]
struct EstimateArgs {
    /// Transitions in the synthetic dataset.
    #[arg(long, default_value_t = 200_000)]
    transitions: usize,
    /// Query points.
    #[arg(long, default_value_t = 4096)]
    points: usize,
    /// Actions (a speeds × turn-rates grid).
    #[arg(long, default_value_t = 25)]
    actions: usize,
    /// Neighbourhood size k.
    #[arg(long, default_value_t = 64)]
    k: usize,
    /// Regression neighbours per action.
    #[arg(long, default_value_t = 16)]
    k_reg: usize,
    /// Estimators to time, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "regression,ipw,dr")]
    estimators: Vec<EstimatorArg>,
    /// u-dimensions to exclude from the metric, comma-separated (e.g. heading).
    #[arg(long, value_delimiter = ',')]
    exclude: Vec<String>,
    /// Seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
}

#[derive(Debug, clap::Args)]
struct PlanBenchArgs {
    /// Supporting-state counts to plan at with the dense collocation.
    #[arg(
        long,
        env = "CAUSALNAV_BENCH_SIZES",
        value_delimiter = ',',
        default_value = "1024,2048,4096"
    )]
    sizes: Vec<usize>,
    /// Supporting-state counts to plan at with the chain.
    #[arg(
        long,
        env = "CAUSALNAV_BENCH_CHAIN_SIZES",
        value_delimiter = ',',
        default_value = "1024,4096,16384,65536"
    )]
    chain_sizes: Vec<usize>,
    /// Discounts per 0.2 s step; every size runs at each.
    #[arg(
        long,
        env = "CAUSALNAV_BENCH_GAMMAS",
        value_delimiter = ',',
        default_value = "0.9,0.99"
    )]
    gammas: Vec<f64>,
    /// Supporting-state layout: grid (16 headings, square x-y grid) or halton.
    #[arg(long, env = "CAUSALNAV_BENCH_LAYOUT", default_value = "grid")]
    layout: LayoutArg,
    /// Size at which the chain's solvers are compared (0 = skip).
    #[arg(long, env = "CAUSALNAV_BENCH_SOLVER_N", default_value_t = 16384)]
    solver_comparison: usize,
    /// Single queries timed per evaluation at its largest size (the batch uses 5× as many).
    #[arg(long, env = "CAUSALNAV_BENCH_QUERIES", default_value_t = 20_000)]
    queries: usize,
}

/// A supporting-state layout of the benchmark problem.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum LayoutArg {
    Grid,
    Halton,
}

/// Print a report as pretty JSON, or the error, and turn it into an exit code.
fn print_json<T: Serialize, E: std::fmt::Display>(what: &str, r: Result<T, E>) -> ExitCode {
    match r.map_err(|e| e.to_string()).and_then(|v| {
        serde_json::to_string_pretty(&v).map_err(|e| format!("cannot encode the report: {e}"))
    }) {
        Ok(s) => {
            println!("{s}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{what}: {e}");
            ExitCode::FAILURE
        }
    }
}

/// A multi-threaded runtime for the service and client commands.
fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))
}

/// Print an error and turn the outcome into an exit code.
fn exit(what: &str, r: Result<(), String>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %e, "{what} failed");
            eprintln!("{what}: {e}");
            ExitCode::FAILURE
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(config) => {
            serve::init_logging(config.log_format, &config.log);
            let r = runtime()
                .and_then(|rt| rt.block_on(serve::run(*config)).map_err(|e| e.to_string()));
            exit("serve", r)
        }
        Command::Query(args) => {
            let r =
                runtime().and_then(|rt| rt.block_on(run_query(&args)).map_err(|e| e.to_string()));
            match r {
                Ok(json) => {
                    println!("{json}");
                    ExitCode::SUCCESS
                }
                Err(e) => exit("query", Err(e)),
            }
        }
        Command::Loadtest(args) => {
            let r = runtime()
                .and_then(|rt| rt.block_on(run_loadtest(&args)).map_err(|e| e.to_string()));
            print_json("loadtest", r)
        }
        Command::Experiment {
            which: ExperimentCommand::Mass(a),
        } => run_mass(&a),
        Command::Bench {
            which: BenchCommand::Estimate(a),
        } => {
            let opts = EstimateBenchOptions {
                transitions: a.transitions,
                points: a.points,
                actions: a.actions,
                k: a.k,
                k_reg: a.k_reg,
                estimators: a
                    .estimators
                    .iter()
                    .map(|e| match e {
                        EstimatorArg::Regression => EstimatorKind::Regression,
                        EstimatorArg::Ipw => EstimatorKind::Ipw,
                        EstimatorArg::Dr => EstimatorKind::Dr,
                    })
                    .collect(),
                exclude: a.exclude,
                seed: a.seed,
            };
            print_json("bench estimate", run_estimate_bench(&opts))
        }
        Command::Bench {
            which: BenchCommand::Plan(a),
        } => print_json(
            "bench plan",
            causalnav::bench::plan::run(&causalnav::bench::plan::PlanBenchOptions {
                collocation_sizes: a.sizes,
                chain_sizes: a.chain_sizes,
                gammas: a.gammas,
                layout: match a.layout {
                    LayoutArg::Grid => causalnav::plan::SupportLayout::Grid,
                    LayoutArg::Halton => causalnav::plan::SupportLayout::Halton,
                },
                solver_comparison_n: a.solver_comparison,
                queries: a.queries,
            }),
        ),
        Command::Bench {
            which: BenchCommand::Upload(a),
        } => {
            let opts = causalnav::bench::upload::UploadBenchOptions {
                rows: a.rows,
                chunk_bytes: a.chunk_bytes,
                seed: a.seed,
            };
            let r = runtime().and_then(|rt| rt.block_on(causalnav::bench::upload::run(&opts)));
            print_json("bench upload", r)
        }
        Command::Experiment {
            which:
                ExperimentCommand::RaceTrack {
                    quick,
                    seed,
                    out,
                    evaluation,
                },
        } => match causalnav::sim::race::race_track_command(quick, seed, &out, evaluation.into()) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("experiment race-track failed: {e}");
                ExitCode::FAILURE
            }
        },
    }
}

fn run_mass(a: &MassArgs) -> ExitCode {
    use causalnav::sim::mass::experiment::{run, MassSettings};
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
