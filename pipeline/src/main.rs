//! The `stellar` command line.
use clap::Parser;
use stellar::cli::Cli;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match stellar::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
