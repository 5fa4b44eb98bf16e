//! The `causalnav` binary; the command line lives in `causalnav::cli`.
fn main() -> std::process::ExitCode {
    causalnav::cli::run()
}
