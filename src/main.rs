//! The `causalnav` command line: `serve`, `query` and `loadtest` (DESIGN §5, §7).
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use causalnav::api::client::{run_loadtest, run_query, LoadtestArgs, QueryArgs};
use causalnav::api::serve::{self, ServeConfig};

/// De-biased motion models and diffusion-MDP policies, as a service.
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
}

fn runtime() -> Result<tokio::runtime::Runtime, std::io::Error> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let rt = match runtime() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result: Result<(), String> = match cli.command {
        Command::Serve(config) => {
            serve::init_logging(config.log_format, &config.log);
            rt.block_on(serve::run(*config)).map_err(|e| e.to_string())
        }
        Command::Query(args) => rt
            .block_on(run_query(&args))
            .map(|json| println!("{json}"))
            .map_err(|e| e.to_string()),
        Command::Loadtest(args) => rt
            .block_on(run_loadtest(&args))
            .map_err(|e| e.to_string())
            .and_then(|report| {
                serde_json::to_string_pretty(&report)
                    .map(|json| println!("{json}"))
                    .map_err(|e| e.to_string())
            }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %e, "causalnav failed");
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
