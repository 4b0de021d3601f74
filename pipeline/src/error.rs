//! Why a run stopped: the failures the dataflow's stages report, each naming the task.

use std::sync::Arc;

use stellar_eval::EvalFailure;
use stellar_memovb::KnowledgeFailure;
use stellar_replay::ReplayFailure;
use stellar_trainer::TrainFailure;

/// A stage of the dataflow that failed, and on which task.
#[derive(Debug, Clone, thiserror::Error)]
pub enum StageError {
    /// Building the learner (text encoder, networks, a checkpoint to restore) failed.
    #[error("setting up the learner: {0:#}")]
    Setup(Arc<anyhow::Error>),
    /// A task could not be planned (e.g. every episode rejected).
    #[error("replay, task {task}: {error}")]
    Replay {
        /// Dataset index of the task.
        task: usize,
        /// The replay stage's error.
        error: Arc<stellar_replay::Error>,
    },
    /// Training (or encoding latents) failed.
    #[error("training, task {} ({}): {error}", task.index, task.instruction)]
    Train {
        /// The task.
        task: stellar_data::Task,
        /// The trainer's error.
        error: Arc<stellar_trainer::Error>,
    },
    /// A knowledge-space update failed.
    #[error("knowledge space, task {task}: {error}")]
    Knowledge {
        /// Dataset index of the task.
        task: usize,
        /// The knowledge stage's error.
        error: Arc<stellar_memovb::Error>,
    },
    /// Evaluation failed.
    #[error("evaluation after stage {stage}: {error}")]
    Evaluate {
        /// Position of the learned task.
        stage: usize,
        /// The rollout's error.
        error: Arc<stellar_eval::Error>,
    },
    /// A checkpoint could not be written.
    #[error("checkpoint after stage {stage}: {error:#}")]
    Checkpoint {
        /// Position of the task.
        stage: usize,
        /// What went wrong.
        error: Arc<anyhow::Error>,
    },
}

impl StageError {
    /// A setup failure.
    pub fn setup(e: anyhow::Error) -> Self {
        StageError::Setup(Arc::new(e))
    }

    /// A checkpoint failure.
    pub fn checkpoint(stage: usize, e: anyhow::Error) -> Self {
        StageError::Checkpoint {
            stage,
            error: Arc::new(e),
        }
    }
}

impl From<ReplayFailure> for StageError {
    fn from(f: ReplayFailure) -> Self {
        StageError::Replay {
            task: f.task,
            error: f.error,
        }
    }
}

impl From<TrainFailure> for StageError {
    fn from(f: TrainFailure) -> Self {
        StageError::Train {
            task: f.task,
            error: f.error,
        }
    }
}

impl From<KnowledgeFailure> for StageError {
    fn from(f: KnowledgeFailure) -> Self {
        StageError::Knowledge {
            task: f.task,
            error: f.error,
        }
    }
}

impl From<EvalFailure> for StageError {
    fn from(f: EvalFailure) -> Self {
        StageError::Evaluate {
            stage: f.stage,
            error: f.error,
        }
    }
}
