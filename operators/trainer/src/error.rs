//! Errors of the trainer operator.

/// What can stop training or evaluation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The policy networks failed.
    #[error(transparent)]
    Policy(#[from] stellar_policy::Error),
    /// The knowledge space failed.
    #[error("knowledge space: {0}")]
    Knowledge(#[from] stellar_knowledge::Error),
    /// The knowledge space's statistics failed.
    #[error(transparent)]
    Statistics(#[from] stellar_memovb::Error),
    /// Sampling failed.
    #[error(transparent)]
    Replay(#[from] stellar_replay::Error),
    /// A rollout failed.
    #[error(transparent)]
    Eval(#[from] stellar_eval::Error),
    /// A torch operation failed.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// Data do not fit the policy.
    #[error("{0}")]
    Data(String),
    /// A configuration value is out of its range.
    #[error("`{key}` = {value}: {reason}")]
    Config {
        /// The configuration key, e.g. `train.lr`.
        key: &'static str,
        /// The offending value.
        value: String,
        /// The rule it breaks.
        reason: String,
    },
    /// Training diverged.
    #[error("training diverged at step {step} of task {task}: loss {loss}")]
    Diverged {
        /// Task index.
        task: usize,
        /// Step within the task.
        step: usize,
        /// The non-finite loss.
        loss: f64,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;
