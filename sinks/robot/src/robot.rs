//! A robot as a deployment drives it: commands go out through [`CommandTransport`], and
//! observations come back.

use crate::error::Result;
use crate::transport::CommandTransport;

/// What the robot reports: its state in the policy's layout, and for a simulator whether the
/// episode's task succeeded or the episode is over.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotObservation {
    /// The robot's own stamp of the observation, in nanoseconds.
    pub stamp_ns: u64,
    /// The state the policy reads (the G1: its joint positions in action-layout order; a
    /// simulator: its observation vector).
    pub state: Vec<f32>,
    /// Where the commanded joints are, by joint name, at the robot's full precision: a robot
    /// commanded by joint positions reports its measured positions (every joint of its
    /// state message); one commanded otherwise reports its rest command (Meta-World's
    /// end-effector displacements: zero). A deployment starts the safety layer from the
    /// first observation's pose and refuses to start without every joint in it; later
    /// observations may leave it empty.
    pub pose: Vec<(String, f64)>,
    /// The task succeeded (simulators; a real robot has no such signal).
    pub success: bool,
    /// The episode is over (simulators: the step limit).
    pub done: bool,
}

/// A robot a deployment drives.
pub trait Robot: CommandTransport {
    /// Starts an episode (a simulator draws its scene from `seed`; a real robot or the
    /// kinematic G1 ignores it) and returns the first observation when there is one already
    /// (a deployment refuses to start without one). A state that arrived malformed or
    /// non-finite is [`crate::Error::BadState`].
    fn start_episode(&mut self, seed: u64) -> Result<Option<RobotObservation>>;
    /// The newest observation that arrived since the last call, if any; a state that arrived
    /// malformed or non-finite is [`crate::Error::BadState`] (other errors: the link failed).
    fn poll(&mut self) -> Result<Option<RobotObservation>>;
    /// The names of the state vector's entries (recorded with each observation).
    fn state_names(&self) -> Vec<String>;
}
