//! The robot sink: deploys a Stellar policy's action chunks to an AgiBot G1 dual-arm robot.
//!
//! - [`Embodiment`]: joints, position and velocity limits, command topics, the control rate
//!   and which joint each action dimension drives; TOML-loadable, with the G1 built in
//!   ([`Embodiment::agibot_g1`], sources in its doc comment).
//! - [`SafetyLayer`]: rejects NaN / infinite actions (naming the step and joint, and engaging
//!   the e-stop), clamps to position limits, limits each step's change against the last
//!   command, and refuses everything while the e-stop is engaged until reset.
//! - [`RobotSink`]: maps chunks to joint commands through the safety layer and hands them to a
//!   [`CommandTransport`]: [`McapLog`] writes ROS 2 `sensor_msgs/msg/JointState` messages
//!   (CDR) to an MCAP deploy log a ROS 2 bridge can replay; a live bridge implements the same
//!   trait.
//!
//! The deploy log reads back as an episode with `stellar-mcap` (the command topics as
//! actions), which is how fleet recordings enter continual training.

mod embodiment;
mod error;
mod mcap_log;
mod safety;
mod sink;
mod transport;

// The CDR codec is the workspace's one, in stellar-ros2; these names stay for existing callers.
pub use embodiment::{Embodiment, Joint, JointGroup};
pub use error::{Error, Result};
pub use mcap_log::McapLog;
pub use safety::{SafeCommand, SafetyLayer};
pub use sink::{ChunkReport, RobotSink};
pub use stellar_ros2::{JOINT_STATE_DEFINITION, JOINT_STATE_SCHEMA, encode_joint_state};
pub use transport::{CommandTransport, JointCommand, MemoryTransport};
