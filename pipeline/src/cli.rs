//! The `stellar` command line: one subcommand per real job.

use clap::{Parser, Subcommand};

use crate::commands;

/// Stellar: continual imitation learning of robot policies (Stellar VLA) as a streaming dataflow.
#[derive(Debug, Parser)]
#[command(name = "stellar", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Continual-learning metrics (FWT, NBT, AUC, Final SR) from success-matrix CSV files, one file per seed.
    Metrics(commands::metrics::MetricsArgs),
    /// Print a resolved configuration (a preset, or a file over its preset), after validating it.
    Config(commands::config::ConfigArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Metrics(args) => commands::metrics::run(&args),
        Command::Config(args) => commands::config::run(&args),
    }
}
