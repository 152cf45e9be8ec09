//! The `fvv` binary: parse arguments, run, turn errors into an exit code.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = fvv_app::cli::Cli::parse();
    match fvv_app::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
