//! The `causalnav` command line.
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// causalnav: de-biased motion models and diffusion-MDP planning.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Machine-readable benchmarks (DESIGN §7).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Planner: B assembly, LU vs plain faer LU, policy iteration, action() latency (JSON).
    Plan {
        /// Supporting-state counts to plan at.
        #[arg(
            long,
            env = "CAUSALNAV_BENCH_SIZES",
            value_delimiter = ',',
            default_value = "1024,2048,4096"
        )]
        sizes: Vec<usize>,
        /// Single queries timed at the largest size (the batch uses 5× as many).
        #[arg(long, env = "CAUSALNAV_BENCH_QUERIES", default_value_t = 20_000)]
        queries: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Bench {
            which: BenchCommand::Plan { sizes, queries },
        } => match causalnav::bench::plan::run(&sizes, queries) {
            Ok(report) => match serde_json::to_string_pretty(&report) {
                Ok(s) => {
                    println!("{s}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("bench plan: cannot encode the report: {e}");
                    ExitCode::FAILURE
                }
            },
            Err(e) => {
                eprintln!("bench plan: {e}");
                ExitCode::FAILURE
            }
        },
    }
}
