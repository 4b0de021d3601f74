//! Episodes: one demonstration of one task, frame by frame.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite};
use crate::image::Image;

/// A task: its index in the dataset's task table and its language instruction.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    /// Index in the dataset's task table (LeRobot `task_index`).
    pub index: usize,
    /// Natural-language instruction, e.g. "Push the puck to a goal.".
    pub instruction: String,
    /// Benchmark-specific name (e.g. Meta-World's `push-v3`), when known.
    // Always written (`null` when unknown): tasks cross timely processes in bincode, which
    // cannot read a struct with a field left out.
    #[serde(default)]
    pub name: Option<String>,
}

/// One time step: what the robot saw and did.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Position within the episode, from 0 (LeRobot `frame_index`).
    pub frame_index: usize,
    /// Seconds since the start of the episode.
    pub timestamp: f32,
    /// Proprioceptive / low-dimensional state (LeRobot `observation.state`).
    pub state: Vec<f32>,
    /// Action taken at this step (LeRobot `action`).
    pub action: Vec<f32>,
    /// Images by camera name (e.g. `corner2`, without the `observation.images.` prefix).
    pub images: BTreeMap<String, Image>,
}

/// One demonstration of one task.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Index of the episode in its dataset.
    pub index: usize,
    /// The task demonstrated.
    pub task: Task,
    /// The frames, in time order.
    pub frames: Vec<Frame>,
    /// Whether the demonstration reached the task's success condition, when known.
    pub success: Option<bool>,
    /// Free-form provenance (simulator seed, configuration vector, ...), kept as JSON.
    pub metadata: BTreeMap<String, serde_json::Value>,
}

impl Episode {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when the episode has no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Checks internal consistency: frame indices 0..n in order, non-decreasing timestamps,
    /// the same state/action widths and camera set (with the same shapes) in every frame, and
    /// finite state and action values. Errors name the episode, frame and field.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| Error::Episode {
            episode: self.index,
            message,
        };
        let Some(first) = self.frames.first() else {
            return Ok(());
        };
        let cameras: BTreeMap<&String, [usize; 3]> =
            first.images.iter().map(|(k, v)| (k, v.shape())).collect();
        let mut last_ts = f32::NEG_INFINITY;
        for (i, f) in self.frames.iter().enumerate() {
            if f.frame_index != i {
                return Err(bad(format!("frame {i} has frame_index {}", f.frame_index)));
            }
            if !f.timestamp.is_finite() || f.timestamp < last_ts {
                return Err(bad(format!(
                    "frame {i} timestamp {} is not finite or goes backwards (previous {last_ts})",
                    f.timestamp
                )));
            }
            last_ts = f.timestamp;
            if f.state.len() != first.state.len() {
                return Err(Error::Shape {
                    what: format!("episode {} frame {i} state", self.index),
                    expected: first.state.len(),
                    actual: f.state.len(),
                });
            }
            if f.action.len() != first.action.len() {
                return Err(Error::Shape {
                    what: format!("episode {} frame {i} action", self.index),
                    expected: first.action.len(),
                    actual: f.action.len(),
                });
            }
            check_finite(
                || format!("episode {} frame {i} state", self.index),
                &f.state,
            )?;
            check_finite(
                || format!("episode {} frame {i} action", self.index),
                &f.action,
            )?;
            let these: BTreeMap<&String, [usize; 3]> =
                f.images.iter().map(|(k, v)| (k, v.shape())).collect();
            if these != cameras {
                return Err(bad(format!(
                    "frame {i} cameras {these:?} differ from frame 0 cameras {cameras:?}"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(i: usize, action: Vec<f32>) -> Frame {
        Frame {
            frame_index: i,
            timestamp: i as f32 * 0.1,
            state: vec![0.0; 3],
            action,
            images: BTreeMap::new(),
        }
    }

    fn episode(frames: Vec<Frame>) -> Episode {
        Episode {
            index: 7,
            task: Task {
                index: 0,
                instruction: "Push the puck to a goal.".into(),
                name: None,
            },
            frames,
            success: Some(true),
            metadata: BTreeMap::new(),
        }
    }

    #[test]
    fn valid_episode_passes() -> Result<()> {
        episode(vec![frame(0, vec![1.0, 2.0]), frame(1, vec![0.5, 0.5])]).validate()
    }

    #[test]
    fn nan_action_names_episode_frame_and_field() {
        let err = episode(vec![
            frame(0, vec![1.0, 2.0]),
            frame(1, vec![f32::NAN, 0.0]),
        ])
        .validate()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
        assert!(err.contains("episode 7 frame 1 action"), "{err}");
    }

    #[test]
    fn ragged_action_is_a_shape_error() {
        let err = episode(vec![frame(0, vec![1.0, 2.0]), frame(1, vec![0.0])]).validate();
        assert!(matches!(
            err,
            Err(Error::Shape {
                expected: 2,
                actual: 1,
                ..
            })
        ));
    }

    #[test]
    fn out_of_order_frames_are_rejected() {
        assert!(
            episode(vec![frame(1, vec![0.0]), frame(0, vec![0.0])])
                .validate()
                .is_err()
        );
    }
}
