//! The `causalnav` command line: `serve`, `query`, `loadtest`, `upload` (docs/design.md §5),
//! `bench` (§7) and `experiment` (§6, run by the `causalnav-experiment` binary). `client` is the
//! gRPC client side of `query` and `loadtest`; `upload` is the REST uploader.

mod client;
mod cpu;
mod upload;

use crate::serve::{self, ServeConfig};
use causalnav_core::bench::estimate::{run as run_estimate_bench, EstimateBenchOptions};
use causalnav_core::estimate::EstimatorKind;
use clap::{Parser, Subcommand, ValueEnum};
use client::{run_loadtest, run_query, LoadtestArgs, QueryArgs};
use serde::Serialize;
use std::process::ExitCode;
use upload::{run_upload, UploadArgs};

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
    /// Stream a file of transitions (NDJSON, CSV or a JSON array) into a dataset over REST;
    /// print the server's report as JSON.
    Upload(UploadArgs),
    /// Import a robot log format through the upload route.
    Import {
        #[command(subcommand)]
        which: ImportCommand,
    },
    /// Machine-readable benchmarks (JSON on stdout, docs/design.md §7).
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Run one of the paper's experiments (docs/design.md §6) with the `causalnav-experiment`
    /// binary beside this one; the arguments pass through unchanged.
    #[command(disable_help_flag = true)]
    Experiment {
        /// The experiment and its options, e.g. `mass --quick --out out/mass`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

#[derive(Debug, Subcommand)]
enum ImportCommand {
    /// A ROS 2 bag (MCAP, CDR messages): pose and command topics resampled at the control
    /// period into transitions (docs/design.md §5.1d).
    Mcap(upload::ImportMcapArgs),
    /// A Parquet file of frames (the LeRobot layout) or transitions, by a column mapping
    /// (docs/design.md §5.1e).
    Parquet(upload::ImportParquetArgs),
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Full moment fields per estimator on synthetic confounded logs.
    Estimate(EstimateArgs),
    /// Planner: B assembly, LU vs plain faer LU, policy iteration, action() latency.
    Plan(PlanBenchArgs),
    /// NDJSON upload into a fresh SQLite file: transitions/s and peak memory.
    Upload(UploadBenchArgs),
    /// A generated ROS 2 bag imported into SQLite through the MCAP upload path, against the
    /// NDJSON upload of as many transitions (docs/design.md §5.1d).
    ImportMcap(McapBenchArgs),
    /// A generated LeRobot-layout Parquet file imported into SQLite through the Parquet upload
    /// path, against the NDJSON upload of as many transitions (docs/design.md §5.1e).
    ImportParquet(ParquetBenchArgs),
    /// An elevation raster through `PUT /v1/maps/{name}` of a server in this process: time
    /// and memory growth, against the decoder alone (docs/design.md §5.1f).
    MapUpload(MapUploadBenchArgs),
    /// `GetAction` on a policy planned on map features: the robot sending every feature
    /// against the server looking the map features up (docs/design.md §2.2).
    MapQuery(MapQueryBenchArgs),
}

#[derive(Debug, clap::Args)]
struct MapQueryBenchArgs {
    /// Calls per block; the two modes alternate block by block.
    #[arg(long, default_value_t = 1000)]
    block: usize,
    /// Timed blocks per mode.
    #[arg(long, default_value_t = 5)]
    blocks: usize,
}

#[derive(Debug, clap::Args)]
struct MapUploadBenchArgs {
    /// Nodes per side of the square raster (4096: 64 MiB of f32).
    #[arg(long, default_value_t = 4096)]
    side: u32,
    /// Bytes per piece the client sends.
    #[arg(long, default_value_t = 64 * 1024)]
    piece_bytes: usize,
}

#[derive(Debug, clap::Args)]
struct ParquetBenchArgs {
    /// Frames to generate (about one transition each).
    #[arg(long, default_value_t = 1_000_000)]
    frames: usize,
    /// Frames per episode.
    #[arg(long, default_value_t = 1000)]
    episode_frames: usize,
    /// Rows per row group.
    #[arg(long, default_value_t = 131_072)]
    row_group_rows: usize,
    /// Seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
}

#[derive(Debug, clap::Args)]
struct McapBenchArgs {
    /// Control ticks to generate (about one transition each).
    #[arg(long, default_value_t = 1_000_000)]
    transitions: usize,
    /// Odometry messages per control period.
    #[arg(long, default_value_t = 2)]
    poses_per_period: usize,
    /// Ticks per episode.
    #[arg(long, default_value_t = 1000)]
    episode_ticks: usize,
    /// Seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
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
    /// The body's encoding: ndjson or csv.
    #[arg(long, default_value = "ndjson")]
    format: UploadFormatArg,
}

/// The encodings the upload benchmark generates.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum UploadFormatArg {
    Ndjson,
    Csv,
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
            // A closed pipe (`... | head`) is the reader's choice, not a crash.
            use std::io::Write;
            match writeln!(std::io::stdout(), "{s}") {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("{what}: cannot write the report: {e}");
                    ExitCode::FAILURE
                }
            }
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

/// Parse the command line and run the command.
pub fn run() -> ExitCode {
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
        Command::Upload(args) => {
            let r =
                runtime().and_then(|rt| rt.block_on(run_upload(&args)).map_err(|e| e.to_string()));
            print_upload("upload", r)
        }
        Command::Import {
            which: ImportCommand::Mcap(args),
        } => {
            let r = runtime().and_then(|rt| {
                rt.block_on(upload::run_import_mcap(&args))
                    .map_err(|e| e.to_string())
            });
            print_upload("import", r)
        }
        Command::Import {
            which: ImportCommand::Parquet(args),
        } => {
            let r = runtime().and_then(|rt| {
                rt.block_on(upload::run_import_parquet(&args))
                    .map_err(|e| e.to_string())
            });
            print_upload("import", r)
        }
        Command::Experiment { args } => run_experiment(&args),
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
            causalnav_core::bench::plan::run(&causalnav_core::bench::plan::PlanBenchOptions {
                collocation_sizes: a.sizes,
                chain_sizes: a.chain_sizes,
                gammas: a.gammas,
                layout: match a.layout {
                    LayoutArg::Grid => causalnav_core::plan::SupportLayout::Grid,
                    LayoutArg::Halton => causalnav_core::plan::SupportLayout::Halton,
                },
                solver_comparison_n: a.solver_comparison,
                queries: a.queries,
            }),
        ),
        Command::Bench {
            which: BenchCommand::Upload(a),
        } => {
            let opts = crate::bench::UploadBenchOptions {
                rows: a.rows,
                chunk_bytes: a.chunk_bytes,
                seed: a.seed,
                format: match a.format {
                    UploadFormatArg::Ndjson => crate::ingest::UploadFormat::Ndjson,
                    UploadFormatArg::Csv => crate::ingest::UploadFormat::Csv,
                },
            };
            let r = runtime().and_then(|rt| rt.block_on(crate::bench::run(&opts)));
            print_json("bench upload", r)
        }
        Command::Bench {
            which: BenchCommand::ImportMcap(a),
        } => {
            let opts = crate::bench::import_mcap::McapBenchOptions {
                transitions: a.transitions,
                poses_per_period: a.poses_per_period,
                episode_ticks: a.episode_ticks,
                seed: a.seed,
            };
            let r = runtime().and_then(|rt| rt.block_on(crate::bench::import_mcap::run(&opts)));
            print_json("bench import-mcap", r)
        }
        Command::Bench {
            which: BenchCommand::ImportParquet(a),
        } => {
            let opts = crate::bench::import_parquet::ParquetBenchOptions {
                frames: a.frames,
                episode_frames: a.episode_frames,
                row_group_rows: a.row_group_rows,
                seed: a.seed,
            };
            let r = runtime().and_then(|rt| rt.block_on(crate::bench::import_parquet::run(&opts)));
            print_json("bench import-parquet", r)
        }
        Command::Bench {
            which: BenchCommand::MapUpload(a),
        } => {
            let opts = crate::bench::map_upload::MapUploadBenchOptions {
                side: a.side,
                piece_bytes: a.piece_bytes,
            };
            let r = runtime().and_then(|rt| rt.block_on(crate::bench::map_upload::run(&opts)));
            print_json("bench map-upload", r)
        }
        Command::Bench {
            which: BenchCommand::MapQuery(a),
        } => {
            let opts = crate::bench::map_query::MapQueryBenchOptions {
                block: a.block,
                blocks: a.blocks,
            };
            let r = runtime().and_then(|rt| rt.block_on(crate::bench::map_query::run(&opts)));
            print_json("bench map-query", r)
        }
    }
}

/// An upload's outcome: its sentence on stderr and its report as JSON, or the refusal.
fn print_upload(what: &str, r: Result<upload::UploadOutcome, String>) -> ExitCode {
    match r {
        Ok(outcome) => {
            eprintln!("{what}: {}", upload::summary(&outcome));
            print_json(what, Ok::<_, String>(outcome.report))
        }
        Err(e) => exit(what, Err(e)),
    }
}

/// Run `causalnav-experiment` from this binary's directory: the experiments link the physics
/// engine, which the server binary does not (docs/design.md §1).
fn run_experiment(args: &[std::ffi::OsString]) -> ExitCode {
    const BIN: &str = "causalnav-experiment";
    let sibling = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(|dir| dir.join(BIN)))
        .filter(|path| path.is_file());
    let Some(path) = sibling else {
        eprintln!(
            "experiment: {BIN} is not beside this binary; build it with \
             `cargo build --release -p causalnav-sim` (or run the experiment directly with \
             `cargo run --release -p causalnav-sim -- <experiment> ...`)"
        );
        return ExitCode::FAILURE;
    };
    match std::process::Command::new(&path).args(args).status() {
        Ok(status) if status.success() => ExitCode::SUCCESS,
        Ok(status) => ExitCode::from(
            status
                .code()
                .and_then(|c| u8::try_from(c).ok())
                .unwrap_or(1),
        ),
        Err(e) => {
            eprintln!("experiment: cannot run {}: {e}", path.display());
            ExitCode::FAILURE
        }
    }
}
