//! The `causalnav` command line.
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// De-biased motion-model learning and diffusion-MDP planning.
#[derive(Parser)]
#[command(name = "causalnav", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one of the paper's experiments in-process (DESIGN §6).
    Experiment {
        #[command(subcommand)]
        which: Experiment,
    },
}

#[derive(Subcommand)]
enum Experiment {
    /// The race-track proof-of-concept: reward against ice coverage per estimator.
    RaceTrack {
        /// CI-sized run (one replicate, 4 trials × 1500 steps, coarser support).
        #[arg(long)]
        quick: bool,
        /// Master seed for terrains, logs and trials.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory for the CSV, SVG and table files.
        #[arg(long, default_value = "results/race-track")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Experiment {
            which: Experiment::RaceTrack { quick, seed, out },
        } => match causalnav::sim::race::race_track_command(quick, seed, &out) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("experiment race-track failed: {e}");
                ExitCode::FAILURE
            }
        },
    }
}
