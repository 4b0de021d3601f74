//! One module per subcommand: its clap arguments and a `run` function.

pub mod close;
pub mod config;
pub mod continue_run;
pub mod demo;
pub mod deploy;
pub mod export;
pub mod fleet_sim;
pub mod import;
pub mod knowledge;
pub mod mcap_topics;
pub mod metrics;
pub mod run;
pub mod serve;
pub mod sim_g1;
