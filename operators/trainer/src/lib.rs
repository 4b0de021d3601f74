//! Stellar's trainer operator: the paper's Algorithm 2 for one task at a time (training on
//! the current task mixed with the replay buffer, periodic knowledge-space updates from the
//! VAE's latents of the knowledge buffer, the replay share at the task's end) and closed-loop
//! evaluation of the resulting policy.
#![forbid(missing_docs)]

mod batch;
mod error;
mod skills;
mod trainer;

pub use crate::batch::{image_tensor, observation, training_batch};
pub use crate::error::{Error, Result};
pub use crate::skills::{SkillKnowledge, SkillState, prior_tensors};
pub use crate::trainer::{
    ContinualTrainer, Inspection, KnowledgeUpdate, StepLog, TaskLog, TrainerConfig,
};
