//! Which topics of a recording hold what: the mapping from MCAP topics to an episode.

use crate::error::{Error, Result};

/// Where an episode's language instruction comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum InstructionSource {
    /// A key of an MCAP metadata record (e.g. record `task`, key `instruction`).
    Metadata {
        /// Metadata record name.
        name: String,
        /// Key within the record.
        key: String,
    },
    /// The first message of a `std_msgs/msg/String` topic.
    Topic(String),
}

/// A camera of the recording: the topic its frames are on and the name they get in the
/// episode (`Frame::images` key; the dataset feature is `observation.images.<name>`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraTopic {
    /// Camera name in the episode, e.g. `front`.
    pub name: String,
    /// A `sensor_msgs/msg/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or
    /// `sensor_msgs/msg/CompressedImage` (jpeg, png) topic.
    pub topic: String,
    /// `[height, width]` to resize every frame to (box filter, as PIL's `Image.BOX`); `None`
    /// keeps the camera's own size.
    pub resize: Option<[usize; 2]>,
}

impl CameraTopic {
    /// A camera kept at its own size.
    pub fn new(name: impl Into<String>, topic: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            topic: topic.into(),
            resize: None,
        }
    }

    /// The same camera resized to `height` x `width`.
    pub fn resized(mut self, height: usize, width: usize) -> Self {
        self.resize = Some([height, width]);
        self
    }
}

/// How to read a robot recording into an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingLayout {
    /// `sensor_msgs/msg/JointState` topics whose positions, concatenated in this order, form
    /// the state.
    pub state_topics: Vec<String>,
    /// `sensor_msgs/msg/JointState` command topics whose positions, concatenated in this order,
    /// form the action.
    pub action_topics: Vec<String>,
    /// Where the instruction is.
    pub instruction: InstructionSource,
    /// Rate the episode is resampled to (frames per second), normally the control rate.
    pub rate_hz: f64,
    /// Cameras whose frames become the frames' images (each frame gets the camera's latest
    /// image at or before its time); empty for a joint-only episode.
    pub cameras: Vec<CameraTopic>,
}

impl RecordingLayout {
    /// A layout without cameras.
    pub fn new(
        state_topics: Vec<String>,
        action_topics: Vec<String>,
        instruction: InstructionSource,
        rate_hz: f64,
    ) -> Self {
        Self {
            state_topics,
            action_topics,
            instruction,
            rate_hz,
            cameras: Vec::new(),
        }
    }

    /// The layout with these cameras.
    pub fn with_cameras(mut self, cameras: Vec<CameraTopic>) -> Self {
        self.cameras = cameras;
        self
    }

    /// Checks the layout: at least one state and one action topic, no topic listed twice
    /// within a role, a finite positive rate; cameras with distinct non-empty names, topics
    /// that no other role uses, and a non-zero resize.
    pub fn validate(&self) -> Result<()> {
        for (field, topics) in [
            ("state_topics", &self.state_topics),
            ("action_topics", &self.action_topics),
        ] {
            if topics.is_empty() {
                return Err(Error::Layout {
                    field,
                    message: "needs at least one topic".into(),
                });
            }
            for (i, t) in topics.iter().enumerate() {
                if topics[..i].contains(t) {
                    return Err(Error::Layout {
                        field,
                        message: format!("topic `{t}` is listed twice"),
                    });
                }
            }
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(Error::Layout {
                field: "rate_hz",
                message: format!("must be a positive number, got {}", self.rate_hz),
            });
        }
        self.validate_cameras()
    }

    fn validate_cameras(&self) -> Result<()> {
        let bad = |message: String| Error::Layout {
            field: "cameras",
            message,
        };
        let instruction_topic = match &self.instruction {
            InstructionSource::Topic(t) => Some(t),
            InstructionSource::Metadata { .. } => None,
        };
        for (i, c) in self.cameras.iter().enumerate() {
            if c.name.is_empty() {
                return Err(bad(format!("camera {i} (topic `{}`) has no name", c.topic)));
            }
            let earlier = &self.cameras[..i];
            if earlier.iter().any(|e| e.name == c.name) {
                return Err(bad(format!("camera name `{}` is listed twice", c.name)));
            }
            if earlier.iter().any(|e| e.topic == c.topic) {
                return Err(bad(format!("topic `{}` is listed twice", c.topic)));
            }
            if self.state_topics.contains(&c.topic)
                || self.action_topics.contains(&c.topic)
                || instruction_topic == Some(&c.topic)
            {
                return Err(bad(format!(
                    "camera `{}` topic `{}` is also a joint or instruction topic",
                    c.name, c.topic
                )));
            }
            if let Some([h, w]) = c.resize
                && (h == 0 || w == 0)
            {
                return Err(bad(format!(
                    "camera `{}` resize {h}x{w} has a zero side",
                    c.name
                )));
            }
        }
        Ok(())
    }

    /// The resampling period in whole nanoseconds (the same rounding the robot sink uses for
    /// its time stamps, so a log written at the rate is read back sample for sample).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> RecordingLayout {
        RecordingLayout::new(
            vec!["/s".into()],
            vec!["/a".into()],
            InstructionSource::Topic("/task".into()),
            30.0,
        )
    }

    #[test]
    fn valid_layout_and_period() {
        assert!(layout().validate().is_ok());
        assert_eq!(layout().period_ns(), 33_333_333);
    }

    #[test]
    fn bad_layouts_name_the_field() {
        let mut l = layout();
        l.rate_hz = 0.0;
        assert!(matches!(
            l.validate(),
            Err(Error::Layout {
                field: "rate_hz",
                ..
            })
        ));
        let mut l = layout();
        l.action_topics.clear();
        assert!(matches!(
            l.validate(),
            Err(Error::Layout {
                field: "action_topics",
                ..
            })
        ));
        let mut l = layout();
        l.state_topics.push("/s".into());
        assert!(matches!(
            l.validate(),
            Err(Error::Layout {
                field: "state_topics",
                ..
            })
        ));
    }

    #[test]
    fn bad_cameras_name_the_field() {
        let ok = layout().with_cameras(vec![
            CameraTopic::new("front", "/cam/front"),
            CameraTopic::new("wrist", "/cam/wrist").resized(64, 64),
        ]);
        assert!(ok.validate().is_ok());
        for cameras in [
            vec![CameraTopic::new("", "/c")],
            vec![CameraTopic::new("a", "/c"), CameraTopic::new("a", "/d")],
            vec![CameraTopic::new("a", "/c"), CameraTopic::new("b", "/c")],
            vec![CameraTopic::new("a", "/s")],
            vec![CameraTopic::new("a", "/task")],
            vec![CameraTopic::new("a", "/c").resized(0, 4)],
        ] {
            let l = layout().with_cameras(cameras.clone());
            assert!(
                matches!(
                    l.validate(),
                    Err(Error::Layout {
                        field: "cameras",
                        ..
                    })
                ),
                "{cameras:?}"
            );
        }
    }
}
