//! A deployment's view: every control tick's command and robot state, the knowledge
//! component the policy is in, and what the safety layer did, on the `tick` timeline.

use crate::entity;
use crate::error::Result;
use crate::sink::RerunSink;

/// Timeline of a deployment's control ticks.
pub const TICK_TIMELINE: &str = "tick";

/// One control tick as the view shows it.
#[derive(Debug, Clone, Copy)]
pub struct DeployFrame<'a> {
    /// Tick number.
    pub tick: u64,
    /// Joint names of `command`.
    pub joints: &'a [String],
    /// The command sent (joint positions), if one was.
    pub command: Option<&'a [f64]>,
    /// Names of `state`.
    pub state_names: &'a [String],
    /// The robot's newest state, if any.
    pub state: Option<&'a [f32]>,
    /// The knowledge component of largest responsibility for the policy's current latent.
    pub component: Option<usize>,
    /// The tick's events (refusals, holds, limits), one line each.
    pub events: &'a [String],
}

impl RerunSink {
    /// Logs one tick: `deploy/command/<joint>` and `deploy/state/<name>` (scalars),
    /// `deploy/knowledge_component` (scalar), `deploy/events` (text).
    pub fn log_deploy_tick(&self, frame: &DeployFrame<'_>) -> Result<()> {
        self.rec
            .set_time_sequence(TICK_TIMELINE, i64::try_from(frame.tick).unwrap_or(i64::MAX));
        if let Some(command) = frame.command {
            for (name, value) in frame.joints.iter().zip(command) {
                self.log(
                    &entity::deploy_command(name),
                    &rerun::Scalars::single(*value),
                )?;
            }
        }
        if let Some(state) = frame.state {
            for (name, value) in frame.state_names.iter().zip(state) {
                self.log(
                    &entity::deploy_state(name),
                    &rerun::Scalars::single(f64::from(*value)),
                )?;
            }
        }
        if let Some(k) = frame.component {
            self.log(entity::DEPLOY_COMPONENT, &rerun::Scalars::single(k as f64))?;
        }
        for line in frame.events {
            self.log(entity::DEPLOY_EVENTS, &rerun::TextLog::new(line.as_str()))?;
        }
        Ok(())
    }
}
