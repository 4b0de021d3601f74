//! Stellar's evaluation operator: closed-loop rollouts that fill one row of the success matrix.
//!
//! A policy acts in action chunks (the paper's chunk of 10): it sees an observation, proposes
//! a chunk, the environment executes it (stopping early on success), and so on until success
//! or the step limit. Evaluation episodes draw their configurations from seeds disjoint from
//! the demonstrations' (see [`EVAL_SEED_OFFSET`]), so no policy is scored on a training scene.
#![forbid(missing_docs)]

mod config;
mod offline;
mod operator;

pub use config::{EvalConfig, EvalMode, held_out_count};
pub use offline::{OfflineScorer, chunk_error};
pub use operator::{EvalFailure, EvalRequest, EvalRow, EvalStage, Evaluate, OnTask};

use stellar_data::{Environment, Observation, ResetRequest, Task};

/// Evaluation seeds start here. Demonstration exports draw `seed + 10^6 * task + attempt`,
/// far below it, and the value stays under 2^32 (numpy seeds).
pub const EVAL_SEED_OFFSET: u64 = 1_000_000_000;

/// Errors of a rollout.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The environment failed.
    #[error("environment, task {task}")]
    Environment {
        /// Task name.
        task: String,
        /// The environment's error.
        #[source]
        source: stellar_data::Error,
    },
    /// The policy failed or produced an unusable chunk.
    #[error("policy, task {task}: {message}")]
    Policy {
        /// Task name.
        task: String,
        /// What went wrong.
        message: String,
    },
    /// A task has too few episodes for offline evaluation to hold some out.
    #[error("task {task}: {message}")]
    Holdout {
        /// Task name.
        task: String,
        /// Why.
        message: String,
    },
    /// A configuration value cannot run.
    #[error("`{key}` = {value}: {reason}")]
    Config {
        /// The key, e.g. `eval.holdout`.
        key: &'static str,
        /// The offending value.
        value: String,
        /// The rule it breaks.
        reason: String,
    },
}

/// One cell of R: its value and the per-episode values it is the mean of (each rollout's
/// success as 1 or 0; each held-out episode's action error), in evaluation-seed order, so
/// intervals can be bootstrapped over them and two methods compared episode by episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Score {
    /// The cell: the mean of `samples`.
    pub value: f64,
    /// Per-episode values.
    pub samples: Vec<f64>,
}

impl Score {
    /// The score whose value is the mean of `samples` (0 for none).
    pub fn of(samples: Vec<f64>) -> Self {
        let value = samples.iter().sum::<f64>() / samples.len().max(1) as f64;
        Self { value, samples }
    }
}

/// Scores a lent policy on one task: one cell of R.
pub trait Scorer {
    /// The score of `policy` on `task` (its `prepare` / `finish` are called around it).
    fn score(&mut self, policy: &mut dyn ChunkPolicy, task: &Task) -> Result<Score>;
}

/// Closed-loop scoring: the success rate of `episodes` rollouts of at most `max_steps` steps
/// in an environment started on first use.
pub struct SimScorer<F, E> {
    /// Starts the environment.
    pub environment: F,
    /// Rollouts per task.
    pub episodes: usize,
    /// Step limit of a rollout.
    pub max_steps: usize,
    env: Option<E>,
}

impl<F, E> SimScorer<F, E> {
    /// A scorer that starts its environment with `environment` when first used.
    pub fn new(environment: F, episodes: usize, max_steps: usize) -> Self {
        Self {
            environment,
            episodes,
            max_steps,
            env: None,
        }
    }
}

impl<F, E> Scorer for SimScorer<F, E>
where
    F: FnMut() -> Result<E>,
    E: Environment,
{
    fn score(&mut self, policy: &mut dyn ChunkPolicy, task: &Task) -> Result<Score> {
        if self.env.is_none() {
            self.env = Some((self.environment)()?);
        }
        let Some(env) = self.env.as_mut() else {
            return Ok(Score::default());
        };
        let (_, rollouts) = success_rate(env, policy, task, self.episodes, self.max_steps)?;
        Ok(Score::of(
            rollouts
                .iter()
                .map(|r| if r.success { 1.0 } else { 0.0 })
                .collect(),
        ))
    }
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// A policy as rollouts drive it: an observation in, a chunk of actions out.
pub trait ChunkPolicy {
    /// Called before a task's rollouts (e.g. to install that task's knowledge prior).
    fn prepare(&mut self, _task: &Task) -> std::result::Result<(), String> {
        Ok(())
    }
    /// Called after a task's rollouts, whatever their outcome (back to the training state).
    fn finish(&mut self) -> std::result::Result<(), String> {
        Ok(())
    }
    /// Called at the start of each episode with its seed (a rollout's evaluation seed; an
    /// offline episode's index). A policy that samples re-seeds its random stream from it,
    /// so an episode's actions depend only on the policy and the seed: `stellar deploy`
    /// replays `stellar run`'s evaluation of a checkpoint exactly.
    fn reset(&mut self, _seed: u64) {}
    /// The next chunk of actions (each of the environment's action width) for `task`.
    fn act(
        &mut self,
        task: &Task,
        observation: &Observation,
    ) -> std::result::Result<Vec<Vec<f32>>, String>;
}

/// The outcome of one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout {
    /// Seed of the episode's configuration.
    pub seed: u64,
    /// Whether the task succeeded.
    pub success: bool,
    /// Environment steps taken.
    pub steps: usize,
}

/// Runs one episode of `task` from `seed`, at most `max_steps` steps.
pub fn rollout(
    env: &mut dyn Environment,
    policy: &mut dyn ChunkPolicy,
    task: &Task,
    seed: u64,
    max_steps: usize,
) -> Result<Rollout> {
    // Datasets may carry only the instruction; the environment knows its tasks' names.
    let name = task
        .name
        .clone()
        .or_else(|| {
            env.spec()
                .tasks
                .iter()
                .find(|t| t.instruction == task.instruction)
                .and_then(|t| t.name.clone())
        })
        .unwrap_or_else(|| task.instruction.clone());
    let env_err = |source| Error::Environment {
        task: name.clone(),
        source,
    };
    let action_dim = env.spec().action_dim;
    let start = env
        .reset(&ResetRequest::seeded(name.clone(), seed))
        .map_err(env_err)?;
    policy.reset(seed);
    let mut observation = start.observation;
    let mut steps = 0;
    while steps < max_steps {
        let mut chunk = policy
            .act(task, &observation)
            .map_err(|message| Error::Policy {
                task: name.clone(),
                message,
            })?;
        if chunk.is_empty() {
            return Err(Error::Policy {
                task: name.clone(),
                message: "returned an empty action chunk".into(),
            });
        }
        if let Some(bad) = chunk
            .iter()
            .find(|a| a.len() != action_dim || a.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::Policy {
                task: name.clone(),
                message: format!(
                    "returned action {bad:?}; the environment takes {action_dim} finite values"
                ),
            });
        }
        chunk.truncate(max_steps - steps);
        let outcome = env.step_chunk(&chunk).map_err(env_err)?;
        steps += outcome.executed.max(1);
        if outcome.success {
            return Ok(Rollout {
                seed,
                success: true,
                steps,
            });
        }
        if outcome.done {
            break;
        }
        observation = outcome.observation;
    }
    Ok(Rollout {
        seed,
        success: false,
        steps,
    })
}

/// Success rate of `task` over `episodes` rollouts seeded `EVAL_SEED_OFFSET + 0, 1, ...`.
pub fn success_rate(
    env: &mut dyn Environment,
    policy: &mut dyn ChunkPolicy,
    task: &Task,
    episodes: usize,
    max_steps: usize,
) -> Result<(f64, Vec<Rollout>)> {
    let mut rollouts = Vec::with_capacity(episodes);
    for i in 0..episodes {
        rollouts.push(rollout(
            env,
            policy,
            task,
            EVAL_SEED_OFFSET + i as u64,
            max_steps,
        )?);
    }
    let wins = rollouts.iter().filter(|r| r.success).count();
    Ok((wins as f64 / episodes.max(1) as f64, rollouts))
}
