//! Meta-World as a robot of the deployment loop (`stellar deploy --robot metaworld`): each
//! command is one environment step on the Meta-World server, its observation comes back as
//! the robot's state, and its success ends the episode. It runs on simulated time (a stepped
//! clock): the simulator is not real-time.
//!
//! The embodiment is Meta-World's action box: end-effector `dx`, `dy`, `dz` and the gripper,
//! each in [-1, 1] (what the server clips to as well), at the 80 Hz of its datasets; the
//! velocity limit is wide enough never to cut (a full-range change per step) and there is no
//! acceleration limit: the actions are end-effector displacements, not joint positions. So
//! the safety layer refuses NaN and wrong widths and clamps to the box, and an action inside
//! it reaches the server exactly as the policy gave it, as in `stellar run`'s evaluation.

use stellar_data::{Environment, ResetRequest, Task};
use stellar_robot::{
    CommandTransport, Embodiment, Joint, JointCommand, JointGroup, Robot, RobotObservation,
    SafetyConfig,
};
use stellar_sim::SimClient;

/// Meta-World's control rate (frames per second of its exported datasets).
pub const METAWORLD_RATE_HZ: f64 = 80.0;
/// The command topic of the Meta-World robot.
pub const METAWORLD_TOPIC: &str = "/metaworld/action";

/// The Meta-World embodiment (see the module's doc).
pub fn metaworld_embodiment() -> Embodiment {
    let joint = |name: &str| Joint {
        name: name.to_string(),
        lower: -1.0,
        upper: 1.0,
        // A change over the whole range in one step: never cut.
        max_velocity: 2.0 * METAWORLD_RATE_HZ,
        // Displacements, not positions: no acceleration to limit.
        max_acceleration: None,
        home: None,
    };
    let joints: Vec<Joint> = ["dx", "dy", "dz", "gripper"].map(joint).into();
    Embodiment {
        name: "metaworld-sawyer".into(),
        control_rate_hz: METAWORLD_RATE_HZ,
        action_layout: joints.iter().map(|j| j.name.clone()).collect(),
        groups: vec![JointGroup {
            name: "end_effector".into(),
            topic: METAWORLD_TOPIC.into(),
            joints,
        }],
    }
}

/// The safety configuration of the Meta-World robot: no acceleration limit (its actions are
/// displacements); the watchdog's deadlines as given (every step answers at once, so they do
/// not fire).
pub fn metaworld_safety(base: &SafetyConfig) -> SafetyConfig {
    SafetyConfig {
        velocity_ramp_s: 0.0,
        ..base.clone()
    }
}

/// A Meta-World server as a robot, on one task at a time.
pub struct MetaWorldRobot {
    env: SimClient,
    task: Option<String>,
    state_dim: usize,
    pending: Option<RobotObservation>,
    step: u64,
}

impl MetaWorldRobot {
    /// The robot on `env`; [`MetaWorldRobot::set_task`] picks the task.
    pub fn new(env: SimClient) -> Self {
        let state_dim = env.spec().state_dim;
        Self {
            env,
            task: None,
            state_dim,
            pending: None,
            step: 0,
        }
    }

    /// The server.
    pub fn env(&self) -> &SimClient {
        &self.env
    }

    /// Later episodes are of `task` (its Meta-World name, else looked up by its instruction).
    pub fn set_task(&mut self, task: &Task) -> anyhow::Result<()> {
        let name = task
            .name
            .clone()
            .or_else(|| {
                self.env
                    .spec()
                    .tasks
                    .iter()
                    .find(|t| t.instruction == task.instruction)
                    .and_then(|t| t.name.clone())
            })
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "Meta-World has no task with the instruction `{}`",
                    task.instruction
                )
            })?;
        self.task = Some(name);
        Ok(())
    }

    /// Shuts the server down.
    pub fn close(mut self) -> anyhow::Result<()> {
        self.env.close()?;
        Ok(())
    }

    fn observation(&mut self, state: Vec<f32>, success: bool, done: bool) -> RobotObservation {
        let o = RobotObservation {
            stamp_ns: self.step,
            state,
            // Where the safety layer starts is set at the episode's start (`start_episode`).
            pose: Vec::new(),
            success,
            done,
        };
        self.step += 1;
        o
    }
}

impl CommandTransport for MetaWorldRobot {
    fn send(&mut self, command: &JointCommand) -> stellar_robot::Result<()> {
        // f64 from the policy's f32 and clamped to [-1, 1]: back to f32 exactly.
        let action: Vec<f32> = command.positions.iter().map(|&v| v as f32).collect();
        let out = self
            .env
            .step(&action)
            .map_err(|e| stellar_robot::Error::Transport(format!("Meta-World step: {e}")))?;
        let o = self.observation(out.observation.state, out.success, out.done);
        self.pending = Some(o);
        Ok(())
    }

    fn finish(&mut self) -> stellar_robot::Result<()> {
        Ok(())
    }
}

impl Robot for MetaWorldRobot {
    fn start_episode(&mut self, seed: u64) -> stellar_robot::Result<Option<RobotObservation>> {
        let task = self.task.clone().ok_or_else(|| {
            stellar_robot::Error::Transport("Meta-World: no task set before the episode".into())
        })?;
        let start = self
            .env
            .reset(&ResetRequest::seeded(task.clone(), seed))
            .map_err(|e| {
                stellar_robot::Error::Transport(format!("Meta-World reset of {task}: {e}"))
            })?;
        self.pending = None;
        let mut first = self.observation(start.observation.state, false, false);
        // The commands are end-effector displacements: an episode starts at rest, the zero
        // displacement, which is where the safety layer starts from.
        first.pose = metaworld_embodiment()
            .joints()
            .map(|j| (j.name.clone(), 0.0))
            .collect();
        Ok(Some(first))
    }

    fn poll(&mut self) -> stellar_robot::Result<Option<RobotObservation>> {
        Ok(self.pending.take())
    }

    fn state_names(&self) -> Vec<String> {
        (0..self.state_dim).map(|i| format!("obs_{i}")).collect()
    }
}
