//! Training samples: one observation with the action chunk that follows it.

use std::collections::BTreeMap;
use std::sync::Arc;

use stellar_data::{Episode, Image, Task};

use crate::error::{Error, Result};

/// One training sample: the observation at frame `frame` of an episode and the `chunk` actions
/// from that frame on. Past the episode's end the last action is repeated (the robot holds its
/// final command), and `valid` says how many actions are real. Serialisable, so timely moves
/// samples between workers as they are (and serialises them only between processes).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChunkSample {
    /// The task, shared by all samples of its episodes.
    #[serde(with = "shared_task")]
    pub task: Arc<Task>,
    /// Episode index in its dataset.
    pub episode: usize,
    /// Frame index of the observation.
    pub frame: usize,
    /// Proprioceptive state at the frame.
    pub state: Vec<f32>,
    /// Camera images at the frame, by feature key.
    pub images: BTreeMap<String, Image>,
    /// `chunk * action_dim` actions, row-major (time first).
    pub actions: Vec<f32>,
    /// Dimension of one action.
    pub action_dim: usize,
    /// How many of the chunk's actions come from the episode (the rest repeat the last one).
    pub valid: usize,
}

impl ChunkSample {
    /// Actions per chunk.
    pub fn chunk(&self) -> usize {
        self.actions.len() / self.action_dim.max(1)
    }
}

/// Cuts an episode into one sample per frame, each with the next `chunk` actions.
pub fn chunk_samples(episode: &Episode, chunk: usize) -> Result<Vec<ChunkSample>> {
    let fail = |message: String| Error::Episode {
        task: episode.task.index,
        episode: episode.index,
        message,
    };
    if chunk == 0 {
        return Err(Error::Invalid("chunk size must be at least 1".into()));
    }
    let Some(first) = episode.frames.first() else {
        return Err(fail("has no frames".into()));
    };
    let action_dim = first.action.len();
    if action_dim == 0 {
        return Err(fail("frame 0 has an empty action".into()));
    }
    let task = Arc::new(episode.task.clone());
    let n = episode.frames.len();
    let mut out = Vec::with_capacity(n);
    for (t, frame) in episode.frames.iter().enumerate() {
        let mut actions = Vec::with_capacity(chunk * action_dim);
        for k in 0..chunk {
            let source = &episode.frames[(t + k).min(n - 1)];
            if source.action.len() != action_dim {
                return Err(fail(format!(
                    "frame {} action has {} values, frame 0 has {action_dim}",
                    source.frame_index,
                    source.action.len()
                )));
            }
            if let Some(bad) = source.action.iter().find(|v| !v.is_finite()) {
                return Err(fail(format!(
                    "frame {} field `action` holds {bad}",
                    source.frame_index
                )));
            }
            actions.extend_from_slice(&source.action);
        }
        out.push(ChunkSample {
            task: Arc::clone(&task),
            episode: episode.index,
            frame: frame.frame_index,
            state: frame.state.clone(),
            images: frame.images.clone(),
            actions,
            action_dim,
            valid: chunk.min(n - t),
        });
    }
    Ok(out)
}

/// Serde for the shared task: the task itself on the wire, shared again on arrival.
mod shared_task {
    use std::sync::Arc;

    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use stellar_data::Task;

    pub fn serialize<S: Serializer>(task: &Arc<Task>, s: S) -> Result<S::Ok, S::Error> {
        task.as_ref().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Arc<Task>, D::Error> {
        Task::deserialize(d).map(Arc::new)
    }
}
