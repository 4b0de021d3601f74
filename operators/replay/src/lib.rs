//! Stellar's replay operator (paper Section 3.1 and Algorithm 2): demonstrations become
//! action-chunk samples; after each task a stratified `q%` of its samples enters the replay
//! buffer `B`; training batches draw uniformly from `B ∪ current task`; the knowledge buffer
//! `B_know` records what the current task trained on, for the knowledge-space updates.
#![forbid(missing_docs)]

mod buffer;
mod error;
mod io;
mod operator;
mod plan;
mod sample;

pub use crate::buffer::{BatchMixer, KnowledgeBuffer, ReplayBuffer};
pub use crate::error::{Error, Result};
pub use crate::io::{FORMAT as REPLAY_FORMAT, load_replay, save_replay};
pub use crate::operator::{Replay, ReplayFailure, ReplaySaved, ReplayStage, ReplayStreams};
pub use crate::plan::{BatchSchedule, TaskPlan};
pub use crate::sample::{ChunkSample, chunk_samples};
