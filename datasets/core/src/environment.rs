//! The closed-loop evaluation interface: a policy acts, an environment answers.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::episode::Task;
use crate::error::{Error, Result};
use crate::image::Image;

/// What an environment offers: backend, tasks, observation and action layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Backend name, e.g. `metaworld`.
    pub backend: String,
    /// Backend version string (simulator package version).
    pub backend_version: String,
    /// Tasks this environment can be reset to, with their instructions.
    pub tasks: Vec<Task>,
    /// Width of the proprioceptive state vector.
    pub state_dim: usize,
    /// Width of one action.
    pub action_dim: usize,
    /// Camera names, in the dataset's order (empty when rendering is off).
    pub cameras: Vec<String>,
    /// Image height and width in pixels.
    pub image_size: [usize; 2],
    /// Step limit of one episode.
    pub max_steps: usize,
    /// Control rate in frames per second (the dataset's `fps`).
    pub fps: f32,
}

/// How to start an episode: which task, and either a seed or an explicit configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResetRequest {
    /// Task name (as in [`Task::name`]).
    pub task: String,
    /// Seed that draws the configuration (object and goal positions).
    pub seed: Option<u64>,
    /// An explicit configuration, as returned in [`EpisodeStart::config`]; wins over `seed`.
    pub config: Option<serde_json::Value>,
}

impl ResetRequest {
    /// Reset `task` with a configuration drawn from `seed`.
    pub fn seeded(task: impl Into<String>, seed: u64) -> Self {
        Self {
            task: task.into(),
            seed: Some(seed),
            config: None,
        }
    }

    /// Reset `task` to exactly `config` (replays a recorded episode's start).
    pub fn with_config(task: impl Into<String>, config: serde_json::Value) -> Self {
        Self {
            task: task.into(),
            seed: None,
            config: Some(config),
        }
    }
}

/// One observation, in the same layout as a dataset [`crate::Frame`].
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Proprioceptive / low-dimensional state.
    pub state: Vec<f32>,
    /// Images by camera name.
    pub images: BTreeMap<String, Image>,
}

/// The start of an episode: first observation, task and the configuration that reproduces it.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeStart {
    /// First observation.
    pub observation: Observation,
    /// The task, with its language instruction.
    pub task: Task,
    /// Backend configuration; passing it back in [`ResetRequest::config`] reproduces the episode.
    pub config: serde_json::Value,
}

/// What one step (or one chunk of steps) led to.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// Observation after the last executed action.
    pub observation: Observation,
    /// Reward of the last executed action.
    pub reward: f32,
    /// Whether the task's success condition holds now.
    pub success: bool,
    /// Whether the episode is over (success reached or step limit hit).
    pub done: bool,
    /// Actions executed by this call (a chunk stops early at success or done).
    pub executed: usize,
    /// Steps taken in the episode so far.
    pub episode_step: usize,
}

/// A closed-loop environment. Implementations: `stellar_sim::SimClient` (Meta-World server).
pub trait Environment {
    /// The environment's layout and tasks.
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode.
    fn reset(&mut self, request: &ResetRequest) -> Result<EpisodeStart>;

    /// Executes one action.
    fn step(&mut self, action: &[f32]) -> Result<StepOutcome>;

    /// Executes actions in order, stopping early once the task succeeds or the episode ends.
    /// The default calls [`Environment::step`] per action; servers answer a chunk in one round trip.
    fn step_chunk(&mut self, actions: &[Vec<f32>]) -> Result<StepOutcome> {
        let mut last = None;
        for (i, a) in actions.iter().enumerate() {
            let mut out = self.step(a)?;
            out.executed = i + 1;
            let stop = out.success || out.done;
            last = Some(out);
            if stop {
                break;
            }
        }
        last.ok_or_else(|| Error::Environment("step_chunk called with no actions".into()))
    }

    /// Shuts the environment down; later calls fail.
    fn close(&mut self) -> Result<()>;
}
