//! Stellar's pipeline crate: configuration, the CLI and (as it lands) the dataflow graph.
#![forbid(missing_docs)]

pub mod checkpoint;
pub mod cli;
pub mod commands;
pub mod config;
pub mod dataflow;
pub mod learner;
pub mod learner_impl;
pub mod rerun_log;
pub mod run;
pub mod setup;
