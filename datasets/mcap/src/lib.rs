//! Fleet ingestion: MCAP recordings of robot episodes into stellar-data [`Episode`]s.
//!
//! A robot of the fleet records each episode as one MCAP file: ROS 2
//! `sensor_msgs/msg/JointState` topics (CDR-encoded) for the measured state, JointState
//! command topics for the actions, and the task's instruction in an MCAP metadata record or on
//! a `std_msgs/msg/String` topic, and camera topics (`sensor_msgs/msg/Image`, or
//! `sensor_msgs/msg/CompressedImage` in JPEG or PNG). A [`RecordingLayout`] says which topic is
//! which (its [`CameraTopic`]s name the cameras, optionally with a size to resize to);
//! [`read_recording`] reads one file and resamples it to the control rate (state interpolated
//! linearly, commands and camera frames held), and [`McapSource`] streams a list or directory
//! of recordings as an [`EpisodeSource`](stellar_data::EpisodeSource) with tasks numbered by
//! instruction and one `observation.images.<camera>` feature per camera.
//!
//! Chunks may be uncompressed, zstd or lz4; messages are CDR of either byte order, decoded by
//! the workspace's one codec, `stellar-ros2`. The reader is tested on files written by rosbags
//! and mcap-ros2-support (`tests/external.rs`).
//!
//! Malformed input (truncated file, unknown schema, NaN values, a wrong dimension, a missing
//! topic, an undecodable image) is an [`Error`] naming the file, and where it applies the topic
//! and field. A recording over its [`RecordingLimits`] (duration, frames, a gap between samples,
//! a clock going backwards, topics, record and decompressed sizes, instruction length and
//! metadata size) is an [`Error::Limit`] naming the limit, found before anything sized from the
//! recording is allocated.
//!
//! [`Episode`]: stellar_data::Episode

mod camera;
mod error;
mod layout;
mod limits;
mod reader;
mod resample;
mod source;

// The CDR codec is the workspace's one, in stellar-ros2; these names stay for existing callers.
pub use error::{Error, Result};
pub use layout::{CameraTopic, InstructionSource, RecordingLayout};
pub use limits::RecordingLimits;
pub use reader::{
    JOINT_STATE_SCHEMA, Recording, STRING_SCHEMA, read_recording, read_recording_bytes,
    read_recording_bytes_with, read_recording_with,
};
pub use source::McapSource;
pub use stellar_ros2::{
    DecodeError, JointState as JointStateMsg, decode_joint_state, decode_string,
};
