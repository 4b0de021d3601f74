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
mod parallel;

pub use config::{EvalConfig, EvalMode, held_out_count};
pub use offline::{OfflineScorer, chunk_error};
pub use operator::{EvalFailure, EvalRequest, EvalRow, EvalStage, Evaluate, OnTask};
pub use parallel::parallel_rollouts;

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

/// Closed-loop scoring: the success rate of `episodes` rollouts of at most `max_steps` steps,
/// run on `workers` environments (processes, for the simulator server) started on first use,
/// in lockstep ([`parallel_rollouts`]).
pub struct SimScorer<F, E> {
    /// Starts one environment.
    pub environment: F,
    /// Rollouts per task.
    pub episodes: usize,
    /// Step limit and replanning of a rollout.
    pub spec: RolloutSpec,
    /// Environments run side by side.
    pub workers: usize,
    envs: Vec<E>,
}

impl<F, E> SimScorer<F, E> {
    /// A scorer that starts `workers` environments with `environment` when first used.
    pub fn new(environment: F, episodes: usize, spec: RolloutSpec, workers: usize) -> Self {
        Self {
            environment,
            episodes,
            spec,
            workers: workers.max(1),
            envs: Vec::new(),
        }
    }
}

impl<F, E> Scorer for SimScorer<F, E>
where
    F: FnMut() -> Result<E>,
    E: Environment + Send,
{
    fn score(&mut self, policy: &mut dyn ChunkPolicy, task: &Task) -> Result<Score> {
        while self.envs.len() < self.workers.min(self.episodes.max(1)) {
            self.envs.push((self.environment)()?);
        }
        let rollouts = parallel_rollouts(&mut self.envs, policy, task, self.episodes, self.spec)?;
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
    /// Called at the start of each episode (of rollout slot 0) with its seed (a rollout's
    /// evaluation seed; an offline episode's). A policy that samples draws an episode's noise
    /// from a stream seeded by it, so an episode's actions depend only on the policy and the
    /// seed: not on the episodes before it, nor on which others run beside it, and `stellar
    /// deploy` replays `stellar run`'s evaluation of a checkpoint exactly.
    fn reset(&mut self, seed: u64) {
        let _ = seed;
    }
    /// The next chunk of actions (each of the environment's action width) for `task` (in
    /// rollout slot 0).
    fn act(
        &mut self,
        task: &Task,
        observation: &Observation,
    ) -> std::result::Result<Vec<Vec<f32>>, String>;
    /// Called when rollout slot `slot` starts the episode of seed `seed` (several rollouts
    /// can be under way at once, one per slot). The default is [`ChunkPolicy::reset`], right
    /// for a policy without per-episode state.
    fn reset_slot(&mut self, slot: usize, seed: u64) {
        let _ = slot;
        self.reset(seed);
    }
    /// One chunk per observation, `observations[i]` that of rollout slot `slots[i]`: every
    /// slot waiting for actions at once, so a policy can answer them in one batch. The
    /// default acts on them one by one, right for a policy without per-episode state.
    fn act_slots(
        &mut self,
        task: &Task,
        slots: &[usize],
        observations: &[&Observation],
    ) -> std::result::Result<Vec<Vec<Vec<f32>>>, String> {
        let _ = slots;
        observations.iter().map(|o| self.act(task, o)).collect()
    }
}

/// How a rollout drives its policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RolloutSpec {
    /// Step limit of the episode.
    pub max_steps: usize,
    /// Actions of each chunk executed before the policy sees a fresh observation and plans
    /// again (receding horizon); 0 executes the whole chunk.
    pub execute: usize,
}

impl RolloutSpec {
    /// At most `max_steps` steps, every chunk executed whole.
    pub fn whole_chunks(max_steps: usize) -> Self {
        Self {
            max_steps,
            execute: 0,
        }
    }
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

/// The name the environment knows `task` by: datasets may carry only the instruction. An
/// instruction that several of the environment's tasks share (LIBERO has such, across scenes
/// and suites), or none, goes to the environment as it is, and the backend resolves it or
/// refuses it naming the candidates.
pub(crate) fn env_task_name(env: &dyn Environment, task: &Task) -> String {
    task.name
        .clone()
        .or_else(|| {
            let mut same = env
                .spec()
                .tasks
                .iter()
                .filter(|t| t.instruction == task.instruction);
            match (same.next(), same.next()) {
                (Some(one), None) => one.name.clone(),
                _ => None,
            }
        })
        .unwrap_or_else(|| task.instruction.clone())
}

/// Refuses an empty chunk or an action that is not `action_dim` finite values; cuts the chunk
/// to what `spec` executes of it with `steps` of the episode taken.
pub(crate) fn checked_chunk(
    mut chunk: Vec<Vec<f32>>,
    action_dim: usize,
    spec: RolloutSpec,
    steps: usize,
    name: &str,
) -> Result<Vec<Vec<f32>>> {
    if chunk.is_empty() {
        return Err(Error::Policy {
            task: name.to_string(),
            message: "returned an empty action chunk".into(),
        });
    }
    if let Some(bad) = chunk
        .iter()
        .find(|a| a.len() != action_dim || a.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::Policy {
            task: name.to_string(),
            message: format!(
                "returned action {bad:?}; the environment takes {action_dim} finite values"
            ),
        });
    }
    if spec.execute > 0 {
        chunk.truncate(spec.execute);
    }
    chunk.truncate(spec.max_steps.saturating_sub(steps));
    Ok(chunk)
}

/// Runs one episode of `task` from `seed`, as `spec` says.
pub fn rollout(
    env: &mut dyn Environment,
    policy: &mut dyn ChunkPolicy,
    task: &Task,
    seed: u64,
    spec: RolloutSpec,
) -> Result<Rollout> {
    let name = env_task_name(env, task);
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
    while steps < spec.max_steps {
        let chunk = policy
            .act(task, &observation)
            .map_err(|message| Error::Policy {
                task: name.clone(),
                message,
            })?;
        let chunk = checked_chunk(chunk, action_dim, spec, steps, &name)?;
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
    spec: RolloutSpec,
) -> Result<(f64, Vec<Rollout>)> {
    let mut rollouts = Vec::with_capacity(episodes);
    for i in 0..episodes {
        rollouts.push(rollout(
            env,
            policy,
            task,
            EVAL_SEED_OFFSET + i as u64,
            spec,
        )?);
    }
    let wins = rollouts.iter().filter(|r| r.success).count();
    Ok((wins as f64 / episodes.max(1) as f64, rollouts))
}
