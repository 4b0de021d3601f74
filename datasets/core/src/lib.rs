//! Stellar's data model: what a demonstration is, independent of where it is stored.
//!
//! - [`Episode`] / [`Frame`]: one demonstration, frame by frame (images per camera as `u8` HWC,
//!   proprioceptive state, action, timestamp), with its [`Task`] (language instruction and index).
//! - [`EpisodeSource`]: a lazy stream of episodes, so a dataset is read one episode at a time and
//!   never loaded whole.
//! - [`FeatureSpec`] / [`DatasetSpec`]: names, shapes and dtypes of what a dataset holds.
//! - [`Environment`]: the closed-loop evaluation interface (reset, step one action or a chunk,
//!   close) implemented by simulator clients such as `stellar-sim`.
//!
//! No torch, no dataflow runtime: every other crate can depend on this one.

mod crash;
mod environment;
mod episode;
mod error;
mod feature;
pub mod g1;
mod image;
mod seed;
mod source;

pub use crash::{CRASH_ENV, crash_point};
pub use environment::{EnvSpec, Environment, EpisodeStart, Observation, ResetRequest, StepOutcome};
pub use episode::{Episode, Frame, Task};
pub use error::{Error, Result};
pub use feature::{DType, DatasetSpec, FeatureSpec};
pub use image::Image;
pub use seed::{TaskRound, position_of, round_of, round_seed, step_seed, task_round, task_seed};
pub use source::{EpisodeSource, VecSource};
