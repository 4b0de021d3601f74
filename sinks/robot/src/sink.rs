//! The robot sink: a policy's action chunks through the safety layer to joint commands.

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::safety::{SafeCommand, SafetyLayer};
use crate::safety_config::SafetyConfig;
use crate::transport::{CommandTransport, JointCommand};

/// What one chunk did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ChunkReport {
    /// Steps (action rows) sent.
    pub steps: usize,
    /// Joint-steps whose target was clamped to the position limits.
    pub clamped: usize,
    /// Joint-steps cut by the velocity limit.
    pub rate_limited: usize,
    /// Joint-steps cut by the acceleration limit.
    pub accel_limited: usize,
}

impl ChunkReport {
    fn add(&mut self, safe: &SafeCommand) {
        self.steps += 1;
        self.clamped += safe.clamped.len();
        self.rate_limited += safe.rate_limited.len();
        self.accel_limited += safe.accel_limited.len();
    }
}

/// One command topic and the slice of the joint vector it carries.
#[derive(Clone, Debug)]
struct Group {
    topic: String,
    names: Vec<String>,
    range: std::ops::Range<usize>,
}

/// Sends action chunks (rows in the dataset's action layout) to a robot through a
/// [`CommandTransport`], one step per control period, each step through the [`SafetyLayer`].
#[derive(Debug)]
pub struct RobotSink<T: CommandTransport> {
    embodiment: Embodiment,
    safety: SafetyLayer,
    transport: T,
    /// For each action dimension, its joint's index in embodiment joint order.
    action_to_joint: Vec<usize>,
    groups: Vec<Group>,
    step: u64,
    start_ns: u64,
    period_ns: u64,
    /// Stamp of the last command sent.
    last_stamp: Option<u64>,
}

impl<T: CommandTransport> RobotSink<T> {
    /// A sink for `embodiment` (validated here) writing to `transport`; time starts at 0 ns.
    pub fn new(embodiment: Embodiment, transport: T) -> Result<Self> {
        embodiment.validate()?;
        let safety = SafetyLayer::new(&embodiment);
        let names = safety.names();
        let action_to_joint = embodiment
            .action_layout
            .iter()
            .map(|a| names.iter().position(|n| n == a))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| Error::Config {
                origin: embodiment.name.clone(),
                field: "action_layout".into(),
                message: "names a joint that no group has".into(),
            })?;
        let mut start = 0;
        let groups = embodiment
            .groups
            .iter()
            .map(|g| {
                let range = start..start + g.joints.len();
                start = range.end;
                Group {
                    topic: g.topic.clone(),
                    names: g.joints.iter().map(|j| j.name.clone()).collect(),
                    range,
                }
            })
            .collect();
        let period_ns = embodiment.period_ns();
        Ok(Self {
            embodiment,
            safety,
            transport,
            action_to_joint,
            groups,
            step: 0,
            start_ns: 0,
            period_ns,
            last_stamp: None,
        })
    }

    /// Stamps commands from `start_ns` on (e.g. the deployment's wall-clock start).
    pub fn with_start_time(mut self, start_ns: u64) -> Self {
        self.start_ns = start_ns;
        self
    }

    /// Enforces the embodiment's acceleration limits under `config` too (see
    /// [`SafetyLayer::with_config`]); the layer starts again from the home positions at rest
    /// (a deployment then anchors it at the robot's measured positions).
    pub fn with_safety(mut self, config: &SafetyConfig) -> Self {
        self.safety = SafetyLayer::with_config(&self.embodiment, config);
        self
    }

    /// The embodiment.
    pub fn embodiment(&self) -> &Embodiment {
        &self.embodiment
    }

    /// Steps sent so far.
    pub fn steps_sent(&self) -> u64 {
        self.step
    }

    /// The last command, embodiment joint order.
    pub fn last_command(&self) -> &[f64] {
        self.safety.last()
    }

    /// Whether the e-stop is engaged.
    pub fn is_estopped(&self) -> bool {
        self.safety.estop_reason().is_some()
    }

    /// Why the e-stop is engaged, if it is.
    pub fn estop_reason(&self) -> Option<&str> {
        self.safety.estop_reason()
    }

    /// The width of an action row (the embodiment's action layout).
    pub fn action_width(&self) -> usize {
        self.action_to_joint.len()
    }

    /// Engages the e-stop: nothing is sent until [`RobotSink::reset`].
    pub fn estop(&mut self, reason: &str) {
        self.safety.engage_estop(reason);
    }

    /// Releases the e-stop; `measured` (embodiment joint order) re-anchors the velocity limit
    /// at the robot's actual positions.
    pub fn reset(&mut self, measured: Option<&[f64]>) -> Result<()> {
        self.safety.reset(measured)
    }

    /// Sends a chunk, one row per control step. The whole chunk is checked first (widths,
    /// finite values) so a bad row sends nothing; a non-finite value also engages the e-stop.
    /// Joints the action layout does not cover hold their last command.
    pub fn send_chunk(&mut self, chunk: &[Vec<f32>]) -> Result<ChunkReport> {
        self.safety.check_armed()?;
        for (row, action) in chunk.iter().enumerate() {
            self.check_row(self.step + row as u64, row, action)?;
        }
        let mut report = ChunkReport::default();
        for (row, action) in chunk.iter().enumerate() {
            let stamp_ns = self.start_ns + self.step * self.period_ns;
            let safe = self.send_checked(row, action, stamp_ns)?;
            report.add(&safe);
        }
        Ok(report)
    }

    /// Sends one action row stamped `stamp_ns` (a deployment's clock) through the safety
    /// layer: refused while e-stopped, for a wrong width, or (engaging the e-stop) for a
    /// non-finite value; returns what was sent.
    pub fn send_step_at(&mut self, action: &[f32], stamp_ns: u64) -> Result<SafeCommand> {
        self.safety.check_armed()?;
        self.check_row(self.step, 0, action)?;
        self.send_checked(0, action, stamp_ns)
    }

    /// Sends the hold command stamped `stamp_ns`: the joints brought to rest within the
    /// acceleration limit and held there ([`SafetyLayer::hold_within`]). Refused while
    /// e-stopped.
    pub fn send_hold_at(&mut self, stamp_ns: u64) -> Result<SafeCommand> {
        let fraction = self.fraction_at(stamp_ns);
        let safe = self.safety.hold_within(fraction)?;
        self.send_positions(&safe.positions, stamp_ns)?;
        self.step += 1;
        Ok(safe)
    }

    /// Starts the safety layer from the robot's measured positions (embodiment joint order,
    /// see [`SafetyLayer::anchor`]): the next command is a first step from rest there, not
    /// from the home pose. The e-stop is left as it is.
    pub fn anchor(&mut self, measured: &[f64]) -> Result<()> {
        self.safety.anchor(measured)?;
        // The robot is at rest where it was measured: the next command is a full period's
        // step from there, whenever the last one went out.
        self.last_stamp = None;
        Ok(())
    }

    /// The part of a control period since the last command, at most 1 (1 for the first).
    fn fraction_at(&self, stamp_ns: u64) -> f64 {
        match self.last_stamp {
            Some(last) if stamp_ns > last => {
                ((stamp_ns - last) as f64 / self.period_ns as f64).min(1.0)
            }
            // A command at (or before) the last one's stamp may not move at all.
            Some(_) => 0.0,
            None => 1.0,
        }
    }

    /// Width and finite values of one row; a non-finite value engages the e-stop.
    fn check_row(&mut self, step: u64, row: usize, action: &[f32]) -> Result<()> {
        let width = self.action_to_joint.len();
        if action.len() != width {
            return Err(Error::ActionWidth {
                step,
                row,
                expected: width,
                actual: action.len(),
            });
        }
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            let err = Error::NonFinite {
                step,
                row,
                joint: self.embodiment.action_layout[i].clone(),
                value: f64::from(action[i]),
            };
            self.safety.engage_estop(err.to_string());
            return Err(err);
        }
        Ok(())
    }

    /// A checked row through the safety layer to the transport.
    fn send_checked(&mut self, row: usize, action: &[f32], stamp_ns: u64) -> Result<SafeCommand> {
        let mut target = self.safety.last().to_vec();
        for (&joint, &value) in self.action_to_joint.iter().zip(action) {
            target[joint] = f64::from(value);
        }
        // A command sooner than a period after the last may move only that part as far.
        let fraction = self.fraction_at(stamp_ns);
        let safe = self
            .safety
            .apply_within(self.step, row, &target, fraction)?;
        self.send_positions(&safe.positions, stamp_ns)?;
        self.step += 1;
        Ok(safe)
    }

    /// One command per group topic.
    fn send_positions(&mut self, positions: &[f64], stamp_ns: u64) -> Result<()> {
        self.last_stamp = Some(stamp_ns);
        for g in &self.groups {
            self.transport.send(&JointCommand {
                topic: g.topic.clone(),
                stamp_ns,
                names: g.names.clone(),
                positions: positions[g.range.clone()].to_vec(),
            })?;
        }
        Ok(())
    }

    /// The transport, e.g. to read the robot behind it.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// The transport, e.g. to write metadata into an MCAP log before commands.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Finishes the transport and hands it back.
    pub fn finish(mut self) -> Result<T> {
        self.transport.finish()?;
        Ok(self.transport)
    }
}
