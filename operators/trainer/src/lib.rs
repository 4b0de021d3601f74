//! Stellar's trainer: the policy being learned ([`PolicyModel`]) and the two dataflow stages
//! that use it, `train` (Algorithm 2's optimisation steps, synchronous with the knowledge
//! space through the feedback edge) and `latent` (a round's items encoded by the current
//! VAE); plus [`ContinualTrainer`], the same algorithm run sequentially from the same pieces.
#![forbid(missing_docs)]

mod adamw;
mod batch;
mod error;
mod latent;
mod lora;
mod model;
mod schedule;
mod train;
mod trainer;

pub use crate::adamw::{AdamW, AdamWConfig};
pub use crate::batch::{image_tensor, observation, training_batch};
pub use crate::error::{Error, Result};
pub use crate::latent::EncodeLatents;
pub use crate::lora::{LoraAdapters, LoraConfig, adapted_weights};
pub use crate::model::{Inspection, PolicyModel, prior_tensors};
pub use crate::schedule::{LrDecay, LrSchedule};
pub use crate::train::{
    LatentRequest, StepLog, TaskCheckpoint, TaskDone, TaskLog, TaskProgress, TaskResume,
    TaskTraining, Train, TrainFailure, TrainStage, TrainStreams, TrainerConfig,
};
pub use crate::trainer::{ContinualTrainer, install_restored, space_kind};
pub use stellar_knowledge::{SkillKnowledge, SkillState};
pub use stellar_memovb::KnowledgeUpdate;
