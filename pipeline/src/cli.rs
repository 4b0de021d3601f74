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
    /// The whole system on a small Meta-World sequence: export demos, train T-Stellar and ER, evaluate, report.
    Demo(commands::demo::DemoArgs),
    /// A continual-learning experiment on a recorded dataset (LeRobot, or HDF5 imported on the way): train, evaluate, report.
    Run(commands::run::RunArgs),
    /// Continue a finished run on a dataset with more tasks: learn the tasks it has not seen.
    Continue(commands::continue_run::ContinueArgs),
    /// Close tasks of an open stream (`run --follow`), or end it.
    Close(commands::close::CloseArgs),
    /// The fleet ingestion service (robots upload MCAP episodes over HTTPS) and the learner following its dataset.
    Serve(commands::serve::ServeArgs),
    /// A simulated fleet: N robot clients record Meta-World scripted experts as ROS 2 MCAP and upload them to `stellar serve`.
    FleetSim(commands::fleet_sim::FleetSimArgs),
    /// Convert LIBERO / robomimic HDF5, AgiBot World HDF5 or MCAP recordings to a LeRobot v3.0 dataset.
    Import(commands::import::ImportArgs),
    /// Run a trained policy closed loop on a robot (the G1 over its bridge, or Meta-World) through the safety layer.
    Deploy(commands::deploy::DeployArgs),
    /// A kinematic AgiBot G1 behind a UDP socket, for `stellar deploy --robot g1`.
    SimG1(commands::sim_g1::SimG1Args),
    /// Export Meta-World scripted-expert demonstrations as a LeRobot v3.0 dataset (CW10 order by default).
    Export(commands::export::ExportArgs),
    /// Fit the knowledge space (DPMM or HDP, memoized VB with moves) to latents from a CSV or .npy file.
    Knowledge(commands::knowledge::KnowledgeArgs),
    /// Continual-learning metrics (FWT, NBT, AUC, Final SR) from success-matrix CSV files, one file per seed.
    Metrics(commands::metrics::MetricsArgs),
    /// Print a resolved configuration (a preset, or a file over its preset), after validating it.
    Config(commands::config::ConfigArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => commands::demo::run(&args),
        Command::Run(args) => commands::run::run(&args),
        Command::Continue(args) => commands::continue_run::run(&args),
        Command::Close(args) => commands::close::run(&args),
        Command::Serve(args) => commands::serve::run(&args),
        Command::FleetSim(args) => commands::fleet_sim::run(&args),
        Command::Import(args) => commands::import::run(&args),
        Command::Deploy(args) => commands::deploy::run(&args),
        Command::SimG1(args) => commands::sim_g1::run(&args),
        Command::Export(args) => commands::export::run(&args),
        Command::Knowledge(args) => commands::knowledge::run(&args),
        Command::Metrics(args) => commands::metrics::run(&args),
        Command::Config(args) => commands::config::run(&args),
    }
}
