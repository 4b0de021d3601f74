//! The experience-replay buffer `B` and the knowledge buffer `B_know` of Algorithm 2.

use std::collections::BTreeMap;

use rand::Rng;

use crate::error::{Error, Result};
use crate::sample::ChunkSample;

/// The replay buffer: after each task, `fraction` of its samples, kept for good.
///
/// Selection is stratified: the task's samples, in (episode, frame) order, are cut into
/// `ceil(fraction * n)` equal strata and one sample is drawn from each, so the kept samples
/// spread over every episode and every phase of the motion rather than clustering by chance.
/// At least one sample is kept per task whenever `fraction > 0`.
#[derive(Debug, Clone, Default)]
pub struct ReplayBuffer {
    fraction: f64,
    tasks: BTreeMap<usize, Vec<ChunkSample>>,
}

impl ReplayBuffer {
    /// An empty buffer keeping `fraction` (in `[0, 1]`) of each task.
    pub fn new(fraction: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&fraction) {
            return Err(Error::Invalid(format!(
                "fraction {fraction} is not in [0, 1]"
            )));
        }
        Ok(Self {
            fraction,
            tasks: BTreeMap::new(),
        })
    }

    /// A buffer holding `tasks` (task key -> kept samples), e.g. read back from a checkpoint.
    pub fn from_tasks(fraction: f64, tasks: BTreeMap<usize, Vec<ChunkSample>>) -> Result<Self> {
        let mut buffer = Self::new(fraction)?;
        buffer.tasks = tasks;
        Ok(buffer)
    }

    /// The fraction of each task that is kept.
    pub fn fraction(&self) -> f64 {
        self.fraction
    }

    /// Every stored task's key and kept samples, in key order.
    pub fn tasks(&self) -> impl Iterator<Item = (usize, &[ChunkSample])> {
        self.tasks.iter().map(|(k, v)| (*k, v.as_slice()))
    }

    /// Number of samples kept for a task of `n` samples.
    pub fn quota(&self, n: usize) -> usize {
        if self.fraction == 0.0 || n == 0 {
            0
        } else {
            ((self.fraction * n as f64).ceil() as usize).clamp(1, n)
        }
    }

    /// Stores the stratified share of a finished task (replacing what it held for that task).
    pub fn add_task(&mut self, task: usize, samples: &[ChunkSample], rng: &mut impl Rng) {
        let mut ordered: Vec<&ChunkSample> = samples.iter().collect();
        ordered.sort_by_key(|s| (s.episode, s.frame));
        let k = self.quota(ordered.len());
        let n = ordered.len();
        let kept = (0..k)
            .map(|s| {
                let lo = s * n / k;
                let hi = ((s + 1) * n / k).max(lo + 1);
                ordered[rng.random_range(lo..hi)].clone()
            })
            .collect();
        self.tasks.insert(task, kept);
    }

    /// All kept samples, task by task.
    pub fn samples(&self) -> impl Iterator<Item = &ChunkSample> {
        self.tasks.values().flatten()
    }

    /// Kept samples of one task.
    pub fn task(&self, task: usize) -> &[ChunkSample] {
        self.tasks.get(&task).map_or(&[], Vec::as_slice)
    }

    /// Total kept samples.
    pub fn len(&self) -> usize {
        self.tasks.values().map(Vec::len).sum()
    }

    /// Whether nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Draws training batches uniformly from the union of the current task's samples and the
/// replay buffer (Algorithm 2: "for data in B ∪ {τ_j}").
#[derive(Debug)]
pub struct BatchMixer<'a> {
    current: &'a [ChunkSample],
    replay: Vec<&'a ChunkSample>,
}

impl<'a> BatchMixer<'a> {
    /// Mixes `current` with everything in `replay`.
    pub fn new(current: &'a [ChunkSample], replay: &'a ReplayBuffer) -> Result<Self> {
        let replay: Vec<&ChunkSample> = replay.samples().collect();
        if current.is_empty() && replay.is_empty() {
            return Err(Error::Empty);
        }
        Ok(Self { current, replay })
    }

    /// Size of the union.
    pub fn len(&self) -> usize {
        self.current.len() + self.replay.len()
    }

    /// Always false: construction fails on an empty union.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `size` samples drawn uniformly with replacement from the union.
    pub fn batch(&self, size: usize, rng: &mut impl Rng) -> Vec<&'a ChunkSample> {
        self.batch_indices(size, rng)
            .into_iter()
            .map(|i| self.get(i))
            .collect()
    }

    /// The draws of [`BatchMixer::batch`] as indices into the union: the current task's
    /// samples first, then the replay buffer's in its order.
    pub fn batch_indices(&self, size: usize, rng: &mut impl Rng) -> Vec<usize> {
        (0..size).map(|_| rng.random_range(0..self.len())).collect()
    }

    /// The `i`-th sample of the union (see [`BatchMixer::batch_indices`]).
    pub fn get(&self, i: usize) -> &'a ChunkSample {
        if i < self.current.len() {
            &self.current[i]
        } else {
            self.replay[i - self.current.len()]
        }
    }
}

/// The knowledge buffer `B_know`: what the current task has trained on (samples, or their
/// indices), cleared at each task boundary; every `N_dp` steps `K_know` items are drawn from
/// it, encoded with the current VAE and handed to the knowledge space.
#[derive(Debug)]
pub struct KnowledgeBuffer<T> {
    items: Vec<T>,
}

impl<T> Default for KnowledgeBuffer<T> {
    fn default() -> Self {
        Self { items: Vec::new() }
    }
}

impl<T: Copy> KnowledgeBuffer<T> {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets everything (start of a task).
    pub fn clear(&mut self) {
        self.items.clear();
    }

    /// Records the items of a training batch.
    pub fn extend(&mut self, batch: &[T]) {
        self.items.extend_from_slice(batch);
    }

    /// Items recorded since the last clear.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// `k` items drawn uniformly without replacement (all of them when fewer than `k`).
    pub fn sample(&self, k: usize, rng: &mut impl Rng) -> Vec<T> {
        rand::seq::index::sample(rng, self.items.len(), k.min(self.items.len()))
            .into_iter()
            .map(|i| self.items[i])
            .collect()
    }
}
