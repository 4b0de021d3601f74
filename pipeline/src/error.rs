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
    #[error("replay, task {task}: {}", with_causes(&**error))]
    Replay {
        /// Dataset index of the task.
        task: usize,
        /// The replay stage's error.
        error: Arc<stellar_replay::Error>,
    },
    /// Training (or encoding latents) failed.
    #[error(
        "training, task {} ({}): {}",
        task.index,
        task.instruction,
        with_causes(&**error)
    )]
    Train {
        /// The task.
        task: stellar_data::Task,
        /// The trainer's error.
        error: Arc<stellar_trainer::Error>,
    },
    /// A knowledge-space update failed.
    #[error("knowledge space, task {task}: {}", with_causes(&**error))]
    Knowledge {
        /// Dataset index of the task.
        task: usize,
        /// The knowledge stage's error.
        error: Arc<stellar_memovb::Error>,
    },
    /// Evaluation failed.
    #[error("evaluation after stage {stage}: {}", with_causes(&**error))]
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

/// `error` followed by each of its causes that its own text does not already say (a stage's
/// error that wraps another, such as a rollout's environment error, names it only as its
/// source), so a failure always ends in what caused it.
fn with_causes(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let line = c.to_string();
        if !line.is_empty() && !text.contains(&line) {
            text.push_str(": ");
            text.push_str(&line);
        }
        cause = c.source();
    }
    text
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_error_ends_in_its_cause() {
        let environment = stellar_eval::Error::Environment {
            task: "hammer-v3".into(),
            source: stellar_data::Error::Environment(Box::new(std::io::Error::other(
                "the simulator went away",
            ))),
        };
        let e = StageError::Evaluate {
            stage: 0,
            error: Arc::new(environment),
        };
        let text = e.to_string();
        assert!(
            text.starts_with("evaluation after stage 0: environment, task hammer-v3: ")
                && text.ends_with("the simulator went away"),
            "{text}"
        );
    }
}
