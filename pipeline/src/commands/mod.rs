//! One module per subcommand: its clap arguments and a `run` function.

pub mod config;
pub mod metrics;
