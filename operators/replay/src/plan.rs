//! A task's draws, made up front: which samples every optimisation step trains on and which
//! items every knowledge update encodes (Algorithm 2's schedule).
//!
//! None of these draws depends on the model, so the `replay` stage makes them all when a task
//! is complete, from one random stream, in the order Algorithm 2 takes them: step s draws its
//! batch from `B ∪ τ_j` (which then joins `B_know`), and when s is an update step the update
//! draws its `K_know` items from `B_know`; after the last step the task's replay share is
//! drawn. The trainer then only looks the indices up.

use std::sync::Arc;

use rand::Rng;
use serde::{Deserialize, Serialize};
use stellar_data::Task;

use crate::buffer::{BatchMixer, KnowledgeBuffer, ReplayBuffer};
use crate::error::{Error, Result};
use crate::sample::ChunkSample;

/// When batches are drawn and knowledge updates run (the paper's hyperparameter table); its
/// keys are part of Stellar's `[train]` table (`stellar_trainer::TrainerConfig` flattens it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchSchedule {
    /// Optimisation steps per task.
    pub steps_per_task: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Update the knowledge space every `n_dp` steps ...
    pub n_dp: usize,
    /// ... while the step is below `n_max`.
    pub n_max: usize,
    /// Items of the knowledge buffer encoded per update.
    pub k_know: usize,
}

impl BatchSchedule {
    /// Checks that the schedule can run; `knowledge` says whether updates happen at all.
    /// Errors name the configuration key.
    pub fn validate(&self, knowledge: bool) -> Result<()> {
        let positive = [
            ("train.steps_per_task", self.steps_per_task),
            ("train.batch_size", self.batch_size),
            ("train.n_dp", self.n_dp),
        ];
        for (key, v) in positive {
            if v == 0 {
                return Err(Error::Invalid(format!(
                    "`{key}` is 0; it must be at least 1"
                )));
            }
        }
        if knowledge {
            for (key, v) in [("train.n_max", self.n_max), ("train.k_know", self.k_know)] {
                if v == 0 {
                    return Err(Error::Invalid(format!(
                        "`{key}` is 0: this variant's knowledge space would never be fitted \
                         (it must be at least 1)"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Whether step `step` (0-based) ends with a knowledge update.
    pub fn is_update(&self, step: usize) -> bool {
        self.n_dp > 0
            && step.is_multiple_of(self.n_dp)
            && step < self.n_max
            && step < self.steps_per_task
    }

    /// The update steps of a task, in order.
    pub fn update_steps(&self) -> Vec<usize> {
        (0..self.steps_per_task)
            .filter(|&s| self.is_update(s))
            .collect()
    }
}

/// Everything a task trains on, with every draw made.
#[derive(Debug, Clone)]
pub struct TaskPlan {
    /// The task (for the multitask bound: the pooled stage).
    pub task: Arc<Task>,
    /// The task's samples, in (episode, frame) order, then the replay buffer's at its start;
    /// batch and item indices point into this list.
    pub pool: Arc<Vec<ChunkSample>>,
    /// How many of `pool` are the task's own samples.
    pub own: usize,
    /// Per optimisation step, the indices of its batch.
    pub batches: Vec<Vec<usize>>,
    /// Per knowledge update: (step, indices of the items to encode).
    pub updates: Vec<(usize, Vec<usize>)>,
    /// Samples in the replay buffer once this task's share is stored.
    pub replay_after: usize,
}

impl TaskPlan {
    /// Draws a task's plan: `samples` mixed with `replay` under `schedule`, the update items
    /// only when `knowledge`; then adds the task's replay share to `replay` (same stream).
    pub fn draw(
        task: Arc<Task>,
        mut samples: Vec<ChunkSample>,
        replay: &mut ReplayBuffer,
        schedule: &BatchSchedule,
        knowledge: bool,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        if samples.is_empty() {
            return Err(Error::Invalid(format!(
                "task {} (\"{}\") has no usable samples: every episode was rejected",
                task.index, task.instruction
            )));
        }
        samples.sort_by_key(|s| (s.episode, s.frame));
        let own = samples.len();
        let mut batches = Vec::with_capacity(schedule.steps_per_task);
        let mut updates = Vec::new();
        let stored: Vec<ChunkSample> = {
            let mixer = BatchMixer::new(&samples, replay)?;
            let mut know = KnowledgeBuffer::new();
            for step in 0..schedule.steps_per_task {
                let drawn = mixer.batch_indices(schedule.batch_size, rng);
                know.extend(&drawn);
                batches.push(drawn);
                if knowledge && schedule.is_update(step) {
                    updates.push((step, know.sample(schedule.k_know, rng)));
                }
            }
            (own..mixer.len()).map(|i| mixer.get(i).clone()).collect()
        };
        let mut pool = samples;
        pool.extend(stored);
        replay.add_task(task.index, &pool[..own], rng);
        Ok(Self {
            task,
            pool: Arc::new(pool),
            own,
            batches,
            updates,
            replay_after: replay.len(),
        })
    }

    /// The samples of step `step`'s batch.
    pub fn batch(&self, step: usize) -> Vec<&ChunkSample> {
        self.batches
            .get(step)
            .map(|b| b.iter().map(|&i| &self.pool[i]).collect())
            .unwrap_or_default()
    }

    /// The items of update `u`, with its step.
    pub fn update(&self, u: usize) -> Option<(usize, Vec<&ChunkSample>)> {
        self.updates
            .get(u)
            .map(|(step, items)| (*step, items.iter().map(|&i| &self.pool[i]).collect()))
    }

    /// The task's own samples.
    pub fn own_samples(&self) -> &[ChunkSample] {
        &self.pool[..self.own]
    }
}
