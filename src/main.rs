//! The `causalnav` command line.
use causalnav::bench::estimate::{run as run_estimate_bench, EstimateBenchOptions};
use causalnav::estimate::EstimatorKind;
use clap::{Parser, Subcommand, ValueEnum};
use std::process::ExitCode;

/// De-biased motion-model learning and diffusion-MDP planning.
#[derive(Debug, Parser)]
#[command(name = "causalnav", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Machine-readable benchmarks (JSON on stdout).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Full moment fields per estimator on synthetic confounded logs.
    Estimate(EstimateArgs),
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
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
            match run_estimate_bench(&opts) {
                Ok(report) => match serde_json::to_string_pretty(&report) {
                    Ok(s) => {
                        println!("{s}");
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("error: {e}");
                        ExitCode::FAILURE
                    }
                },
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
