//! The safety layer between the policy and the robot: finite values only, position clamps,
//! a per-step velocity limit against the last command, a per-step acceleration limit against
//! the last step's change, and a latching e-stop.

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::safety_config::SafetyConfig;

/// A command that passed the safety layer, with what the layer changed.
#[derive(Clone, Debug, PartialEq)]
pub struct SafeCommand {
    /// Joint positions to send, in embodiment joint order.
    pub positions: Vec<f64>,
    /// Joints (indices) whose target was outside the position limits and was clamped.
    pub clamped: Vec<usize>,
    /// Joints whose step from the last command exceeded `max_velocity / rate` and was cut.
    pub rate_limited: Vec<usize>,
    /// Joints whose change of step (from the last step's) exceeded the acceleration limit
    /// (`max_acceleration / rate²`) and was cut.
    pub accel_limited: Vec<usize>,
}

/// Per-joint limits and the last command sent.
#[derive(Clone, Debug)]
pub struct SafetyLayer {
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Largest change per control step: `max_velocity / control_rate_hz`.
    max_step: Vec<f64>,
    /// Largest change of the per-step change: `max_acceleration / control_rate_hz²`
    /// (infinite without an acceleration limit).
    max_step_change: Vec<f64>,
    last: Vec<f64>,
    /// The last step's change of each joint (its velocity times the period).
    last_delta: Vec<f64>,
    estop: Option<String>,
}

impl SafetyLayer {
    /// The layer for `embodiment` (joints in its order), starting from the home positions at
    /// rest: position and velocity limits only (no acceleration limit).
    pub fn new(embodiment: &Embodiment) -> Self {
        let joints: Vec<_> = embodiment.joints().collect();
        let dt = 1.0 / embodiment.control_rate_hz;
        Self {
            names: joints.iter().map(|j| j.name.clone()).collect(),
            lower: joints.iter().map(|j| j.lower).collect(),
            upper: joints.iter().map(|j| j.upper).collect(),
            max_step: joints.iter().map(|j| j.max_velocity * dt).collect(),
            max_step_change: vec![f64::INFINITY; joints.len()],
            last: joints.iter().map(|j| j.home_position()).collect(),
            last_delta: vec![0.0; joints.len()],
            estop: None,
        }
    }

    /// The layer for `embodiment` with `config`'s acceleration limit: each joint's is
    /// `max_velocity / velocity_ramp_s` (none when the ramp is 0).
    pub fn with_config(embodiment: &Embodiment, config: &SafetyConfig) -> Self {
        let mut layer = Self::new(embodiment);
        if config.velocity_ramp_s > 0.0 {
            let dt = 1.0 / embodiment.control_rate_hz;
            layer.max_step_change = embodiment
                .joints()
                .map(|j| j.max_velocity / config.velocity_ramp_s * dt * dt)
                .collect();
        }
        layer
    }

    /// Joint names, in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The last command sent (or the start positions).
    pub fn last(&self) -> &[f64] {
        &self.last
    }

    /// Why the e-stop is engaged, if it is.
    pub fn estop_reason(&self) -> Option<&str> {
        self.estop.as_deref()
    }

    /// Engages the e-stop: every command is refused until [`SafetyLayer::reset`].
    pub fn engage_estop(&mut self, reason: impl Into<String>) {
        // The first reason is the one that matters; later ones are consequences.
        if self.estop.is_none() {
            self.estop = Some(reason.into());
        }
    }

    /// Refuses with [`Error::EStopped`] while the e-stop is engaged.
    pub fn check_armed(&self) -> Result<()> {
        match &self.estop {
            Some(reason) => Err(Error::EStopped {
                reason: reason.clone(),
            }),
            None => Ok(()),
        }
    }

    /// Releases the e-stop. `measured` (the robot's current joint positions, embodiment order)
    /// becomes the reference of the velocity limit; without it the last command stays the
    /// reference. Measured positions must be finite; they are clamped into the limits.
    pub fn reset(&mut self, measured: Option<&[f64]>) -> Result<()> {
        if let Some(m) = measured {
            if m.len() != self.names.len() {
                return Err(Error::Reset(format!(
                    "{} positions given for {} joints",
                    m.len(),
                    self.names.len()
                )));
            }
            if let Some(i) = m.iter().position(|v| !v.is_finite()) {
                return Err(Error::Reset(format!(
                    "joint `{}`: non-finite measured position {}",
                    self.names[i], m[i]
                )));
            }
            self.last = m
                .iter()
                .enumerate()
                .map(|(i, v)| v.clamp(self.lower[i], self.upper[i]))
                .collect();
        }
        self.last_delta.iter_mut().for_each(|d| *d = 0.0);
        self.estop = None;
        Ok(())
    }

    /// The hold command: the last safe position again, the joints at rest (what the watchdog
    /// sends while observations are late). Refused while e-stopped.
    pub fn hold(&mut self) -> Result<SafeCommand> {
        self.check_armed()?;
        self.last_delta.iter_mut().for_each(|d| *d = 0.0);
        Ok(SafeCommand {
            positions: self.last.clone(),
            clamped: Vec::new(),
            rate_limited: Vec::new(),
            accel_limited: Vec::new(),
        })
    }

    /// Passes one target (embodiment joint order) through the layer: refused while e-stopped;
    /// a non-finite target is refused and engages the e-stop (a policy emitting NaN is not
    /// safe to keep running); otherwise clamped to the limits, then each joint's change from
    /// the last step's is cut to the acceleration limit's, then each joint's change from the
    /// last command to its per-step maximum (the velocity limit wins where the two disagree);
    /// a step the acceleration limit would carry past a position limit stops at the limit. The result becomes the last command. `step` and
    /// `row` only label errors.
    pub fn apply(&mut self, step: u64, row: usize, target: &[f64]) -> Result<SafeCommand> {
        self.apply_within(step, row, target, 1.0)
    }

    /// [`SafetyLayer::apply`] for a command that follows the last one after `fraction` of a
    /// control period (in (0, 1]; a tick that comes early): the velocity limit allows that
    /// fraction of a period's change, so the speed stays within the limit whatever the
    /// loop's jitter.
    pub fn apply_within(
        &mut self,
        step: u64,
        row: usize,
        target: &[f64],
        fraction: f64,
    ) -> Result<SafeCommand> {
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            1.0
        };
        self.check_armed()?;
        if target.len() != self.names.len() {
            return Err(Error::ActionWidth {
                step,
                row,
                expected: self.names.len(),
                actual: target.len(),
            });
        }
        if let Some(i) = target.iter().position(|v| !v.is_finite()) {
            let err = Error::NonFinite {
                step,
                row,
                joint: self.names[i].clone(),
                value: target[i],
            };
            self.engage_estop(err.to_string());
            return Err(err);
        }
        let mut out = SafeCommand {
            positions: Vec::with_capacity(target.len()),
            clamped: Vec::new(),
            rate_limited: Vec::new(),
            accel_limited: Vec::new(),
        };
        for (i, &t) in target.iter().enumerate() {
            let clamped = t.clamp(self.lower[i], self.upper[i]);
            if clamped != t {
                out.clamped.push(i);
            }
            let mut delta = clamped - self.last[i];
            let mut cut = false;
            let (lo, hi) = (
                self.last_delta[i] - self.max_step_change[i],
                self.last_delta[i] + self.max_step_change[i],
            );
            if delta < lo || delta > hi {
                out.accel_limited.push(i);
                delta = delta.clamp(lo, hi);
                cut = true;
            }
            // The velocity limit comes last: it holds even where it brakes harder than the
            // acceleration limit allows (a tick that comes early).
            let max_step = self.max_step[i] * fraction;
            if delta.abs() > max_step {
                out.rate_limited.push(i);
                delta = max_step.copysign(delta);
                cut = true;
            }
            // An uncut target is sent exactly as clamped (no rounding through the delta).
            let position = if cut {
                (self.last[i] + delta).clamp(self.lower[i], self.upper[i])
            } else {
                clamped
            };
            self.last_delta[i] = position - self.last[i];
            out.positions.push(position);
        }
        self.last.clone_from(&out.positions);
        Ok(out)
    }
}
