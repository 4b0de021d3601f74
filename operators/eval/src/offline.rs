//! Offline evaluation: a policy scored by how far its action chunks are from the demonstrated
//! actions on each task's held-out episodes, for data no simulator can replay.

use std::collections::BTreeMap;

use stellar_data::{Episode, Observation, Task};

use crate::{ChunkPolicy, Error, Result, Score, Scorer};

/// Where a task's held-out episodes come from (the pipeline reads them from the dataset).
pub type HeldOut = Box<dyn FnMut(&Task) -> std::result::Result<Vec<Episode>, String>>;

/// Scores a task by the mean squared action error on its held-out episodes: the policy acts
/// as in closed loop, a chunk every chunk-length steps, but on the demonstration's own
/// observations; each predicted action is compared with the demonstrated one at the same step
/// (a chunk running past the episode's end is compared as far as it goes). An episode's
/// error is the mean over its compared values, the task's the mean over its episodes. Lower
/// is better; 0 is a perfect imitation.
pub struct OfflineScorer {
    held_out: HeldOut,
    cache: BTreeMap<String, Vec<Episode>>,
}

impl OfflineScorer {
    /// A scorer that reads each task's held-out episodes once, with `held_out`.
    pub fn new(held_out: HeldOut) -> Self {
        Self {
            held_out,
            cache: BTreeMap::new(),
        }
    }
}

/// The summed squared difference between `chunk` and the demonstrated `actions` (as many as
/// both have) and the number of values compared; an error when a predicted action has the
/// wrong width or a non-finite value.
pub fn chunk_error(chunk: &[Vec<f32>], actions: &[&[f32]], task: &str) -> Result<(f64, usize)> {
    let (mut sum, mut count) = (0.0, 0);
    for (predicted, demonstrated) in chunk.iter().zip(actions) {
        if predicted.len() != demonstrated.len() || predicted.iter().any(|v| !v.is_finite()) {
            return Err(Error::Policy {
                task: task.to_string(),
                message: format!(
                    "returned action {predicted:?}; the demonstrations have {} finite values",
                    demonstrated.len()
                ),
            });
        }
        for (p, d) in predicted.iter().zip(demonstrated.iter()) {
            sum += (f64::from(*p) - f64::from(*d)).powi(2);
            count += 1;
        }
    }
    Ok((sum, count))
}

impl Scorer for OfflineScorer {
    fn score(&mut self, policy: &mut dyn ChunkPolicy, task: &Task) -> Result<Score> {
        let name = task
            .name
            .clone()
            .unwrap_or_else(|| task.instruction.clone());
        if !self.cache.contains_key(&task.instruction) {
            let episodes = (self.held_out)(task).map_err(|message| Error::Policy {
                task: name.clone(),
                message: format!("reading the held-out episodes: {message}"),
            })?;
            self.cache.insert(task.instruction.clone(), episodes);
        }
        let episodes = self
            .cache
            .get(&task.instruction)
            .map_or(&[][..], Vec::as_slice);
        if episodes.iter().all(Episode::is_empty) {
            return Err(Error::Policy {
                task: name,
                message: "no held-out frames to evaluate on".into(),
            });
        }
        let mut samples = Vec::with_capacity(episodes.len());
        for episode in episodes.iter().filter(|e| !e.is_empty()) {
            let (mut sum, mut count) = (0.0, 0usize);
            policy.reset(crate::EVAL_SEED_OFFSET + episode.index as u64);
            let mut t = 0;
            while t < episode.len() {
                let frame = &episode.frames[t];
                let observation = Observation {
                    state: frame.state.clone(),
                    images: frame.images.clone(),
                };
                let chunk = policy
                    .act(task, &observation)
                    .map_err(|message| Error::Policy {
                        task: name.clone(),
                        message,
                    })?;
                if chunk.is_empty() {
                    return Err(Error::Policy {
                        task: name,
                        message: "returned an empty action chunk".into(),
                    });
                }
                let actions: Vec<&[f32]> = episode.frames[t..]
                    .iter()
                    .take(chunk.len())
                    .map(|f| f.action.as_slice())
                    .collect();
                let (s, c) = chunk_error(&chunk, &actions, &name)?;
                sum += s;
                count += c;
                t += chunk.len();
            }
            samples.push(sum / count.max(1) as f64);
        }
        Ok(Score::of(samples))
    }
}
