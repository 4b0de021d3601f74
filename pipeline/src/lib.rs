//! Stellar's pipeline crate: configuration, the CLI, the dataflow graph and its sinks.
#![forbid(missing_docs)]

pub mod checkpoint;
pub mod cli;
pub mod cluster;
pub mod commands;
pub mod config;
pub mod dataflow;
pub mod deploy_view;
pub mod deployed;
pub mod error;
pub mod feed;
mod feeder;
pub mod fleet;
pub mod import;
mod learner;
pub mod lock;
pub mod metaworld_robot;
pub mod rerun_log;
pub mod run;
pub mod setup;
pub mod sinks;
