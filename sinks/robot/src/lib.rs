//! The robot sink: deploys a Stellar policy's action chunks to an AgiBot G1 dual-arm robot.
//!
//! - [`Embodiment`]: joints, position, velocity and acceleration limits, command topics, the
//!   control rate and which joint each action dimension drives; TOML-loadable, with the G1
//!   built in ([`Embodiment::agibot_g1`], sources in its doc comment).
//! - [`SafetyLayer`]: rejects NaN / infinite actions (naming the step and joint, and engaging
//!   the e-stop), clamps to position limits, limits each step's change of step (acceleration:
//!   the embodiment's, tightened by a [`SafetyConfig`]; braking in time for a position limit)
//!   and its change against the last command (velocity, scaled down for a tick that comes
//!   early), starts from the robot's measured positions ([`SafetyLayer::anchor`]), and refuses
//!   everything while the e-stop is engaged until reset.
//! - [`RobotSink`]: maps chunks to joint commands through the safety layer and hands them to a
//!   [`CommandTransport`]: [`McapLog`] writes ROS 2 `sensor_msgs/msg/JointState` messages
//!   (CDR) to an MCAP deploy log a ROS 2 bridge can replay; a live bridge implements the same
//!   trait.
//! - [`Deployment`]: the closed loop of `stellar deploy`: a [`ChunkSource`] (the policy) on a
//!   [`Robot`] at the control rate, anchored at the robot's first state (refusing to start
//!   without one), under the safety layer and the [`Watchdog`] of a [`SafetyConfig`] (a state
//!   counts only when the robot's own stamp advances; a malformed or NaN state holds and ends
//!   the episode), on an injected [`Clock`]; every command, state and [`DeployEvent`] in the
//!   MCAP deploy log.
//! - The robot link ([`wire`]): ROS 2 messages (CDR) in datagrams; [`UdpRobot`] speaks it to a
//!   bridge, [`SimG1`] is a kinematic G1 behind it ([`LocalSimG1`] in-process, or UDP) that
//!   checks every command it receives against the limits, can start away from home and can
//!   fail its state stream ([`StateFault`]).
//!
//! The deploy log reads back as an episode with `stellar-mcap` (the command topics as
//! actions), which is how fleet recordings enter continual training.

mod clock;
mod deploy;
mod embodiment;
mod error;
mod mcap_log;
mod robot;
mod safety;
mod safety_config;
mod sim_g1;
mod sink;
mod transport;
mod udp;
mod watchdog;
pub mod wire;

// The CDR codec is the workspace's one, in stellar-ros2; these names stay for existing callers.
pub use clock::{Clock, SteppedClock, SystemClock};
pub use deploy::{
    ChunkSource, DeployEvent, DeployObserver, Deployment, EpisodeOutcome, Recorded, Tick,
};
pub use embodiment::{Embodiment, Joint, JointGroup};
pub use error::{Error, Result};
pub use mcap_log::{EVENT_TOPIC, McapLog};
pub use robot::{Robot, RobotObservation};
pub use safety::{ANCHOR_TOLERANCE, SafeCommand, SafetyLayer};
pub use safety_config::SafetyConfig;
pub use sim_g1::{LocalSimG1, SimG1, StateFault};
pub use sink::{ChunkReport, RobotSink};
pub use stellar_ros2::{JOINT_STATE_DEFINITION, JOINT_STATE_SCHEMA, encode_joint_state};
pub use transport::{CommandTransport, JointCommand, MemoryTransport};
pub use udp::UdpRobot;
pub use watchdog::{Arrival, Freshness, Watchdog};
