//! The safety layer between the policy and the robot: finite values only, position clamps,
//! a per-step velocity limit against the last command, a per-step acceleration limit against
//! the last step's change, and a latching e-stop. A deployment anchors it at the robot's
//! measured positions ([`SafetyLayer::anchor`]) before its first command, so that command
//! moves from where the robot is, not from the embodiment's home.

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::safety_config::SafetyConfig;

/// How far outside its limits a measured position may be and still anchor the layer (then at
/// the limit), in position units: encoder noise at a hard stop, not a robot out of range.
pub const ANCHOR_TOLERANCE: f64 = 1e-3;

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

    /// The layer for `embodiment` with its acceleration limits under `config`: each joint's
    /// is [`crate::Joint::acceleration_limit`] (the embodiment's `max_acceleration`, tightened
    /// by `max_velocity / velocity_ramp_s`; none when neither is set).
    pub fn with_config(embodiment: &Embodiment, config: &SafetyConfig) -> Self {
        let mut layer = Self::new(embodiment);
        let dt = 1.0 / embodiment.control_rate_hz;
        layer.max_step_change = embodiment
            .joints()
            .map(|j| {
                j.acceleration_limit(config.velocity_ramp_s)
                    .map_or(f64::INFINITY, |a| a * dt * dt)
            })
            .collect();
        layer
    }

    /// Starts the layer from the robot's measured positions (embodiment joint order), the
    /// joints at rest: the next command moves from there, within the velocity and
    /// acceleration limits. Every position must be finite and within its joint's limits (up
    /// to [`ANCHOR_TOLERANCE`], then taken at the limit); otherwise nothing changes and the
    /// error names the joint. The e-stop is left as it is: anchoring is not a reset.
    pub fn anchor(&mut self, measured: &[f64]) -> Result<()> {
        if measured.len() != self.names.len() {
            return Err(Error::Anchor(format!(
                "{} measured positions for {} joints",
                measured.len(),
                self.names.len()
            )));
        }
        for (i, &m) in measured.iter().enumerate() {
            let (lo, hi) = (self.lower[i], self.upper[i]);
            if !(m.is_finite() && lo - ANCHOR_TOLERANCE <= m && m <= hi + ANCHOR_TOLERANCE) {
                return Err(Error::Anchor(format!(
                    "joint `{}` is measured at {m}, outside its limits [{lo}, {hi}]",
                    self.names[i]
                )));
            }
        }
        self.last = measured
            .iter()
            .enumerate()
            .map(|(i, m)| m.clamp(self.lower[i], self.upper[i]))
            .collect();
        self.last_delta.iter_mut().for_each(|d| *d = 0.0);
        Ok(())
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

    /// The hold command: each joint comes to rest as fast as its acceleration limit allows
    /// (at once without one), then stays where it stopped (what the watchdog sends while
    /// observations are late). Stopping at once from speed would be a jerk the acceleration
    /// limit forbids; a joint at rest, or slower than one period's acceleration step, stops at
    /// the last command. Refused while e-stopped.
    pub fn hold(&mut self) -> Result<SafeCommand> {
        self.hold_within(1.0)
    }

    /// [`SafetyLayer::hold`] for a command `fraction` of a period after the last (see
    /// [`SafetyLayer::apply_within`]): the braking step is cut to that fraction of the
    /// velocity limit's too.
    pub fn hold_within(&mut self, fraction: f64) -> Result<SafeCommand> {
        self.check_armed()?;
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            1.0
        };
        let mut out = SafeCommand {
            positions: Vec::with_capacity(self.last.len()),
            clamped: Vec::new(),
            rate_limited: Vec::new(),
            accel_limited: Vec::new(),
        };
        for i in 0..self.last.len() {
            let d = self.last_delta[i];
            // One braking step: the last step less what the acceleration limit allows to
            // shed per step, never reversing (an infinite limit sheds everything).
            let mut step = (d.abs() - self.max_step_change[i]).max(0.0).copysign(d);
            let max_step = self.max_step[i] * fraction;
            if step.abs() > max_step {
                out.rate_limited.push(i);
                step = max_step.copysign(step);
            }
            let position = if step == 0.0 {
                self.last[i]
            } else {
                (self.last[i] + step).clamp(self.lower[i], self.upper[i])
            };
            self.last_delta[i] = position - self.last[i];
            out.positions.push(position);
        }
        self.last.clone_from(&out.positions);
        Ok(out)
    }

    /// Passes one target (embodiment joint order) through the layer: refused while e-stopped;
    /// a non-finite target is refused and engages the e-stop (a policy emitting NaN is not
    /// safe to keep running); otherwise clamped to the limits, then each joint's change from
    /// the last step's is cut to the acceleration limit's, then each joint's change from the
    /// last command to its per-step maximum (the velocity limit wins where the two disagree);
    /// a joint moving toward a position limit brakes in time to stop there within the
    /// acceleration limit. Approaching a target faster than it can stop, a joint overshoots
    /// it (within the limits; the next targets bring it back). The result becomes the last
    /// command. `step` and `row` only label errors.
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
            // Brake for the position limit it moves toward: no step larger than one it can
            // still stop after, braking as hard as the acceleration limit allows, at the
            // limit (so the limit never stops it at once, a deceleration the acceleration
            // limit forbids). From rest within the limits the cap is always reachable within
            // the acceleration limit; never brake harder than that limit allows.
            let a = self.max_step_change[i];
            if a.is_finite() && delta != 0.0 {
                let room = if delta > 0.0 {
                    self.upper[i] - self.last[i]
                } else {
                    self.last[i] - self.lower[i]
                };
                let cap = stoppable_step(room, a);
                if delta.abs() > cap {
                    delta = if delta > 0.0 {
                        cap.max(lo)
                    } else {
                        (-cap).min(hi)
                    };
                    if !out.accel_limited.contains(&i) {
                        out.accel_limited.push(i);
                    }
                    cut = true;
                }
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

/// The largest step a joint may take toward a limit `room` away and still stop at or before
/// it, braking by `a` of step per tick after it (steps `s`, `s - a`, `s - 2a`, ... while
/// positive): with `n` braking steps, `(n + 1) s - a n (n + 1) / 2 <= room`.
fn stoppable_step(room: f64, a: f64) -> f64 {
    if room <= 0.0 {
        return 0.0;
    }
    // n: the most whole braking steps of a full-size-a ladder that fit in `room`.
    let mut n = (((1.0 + 8.0 * room / a).sqrt() - 1.0) / 2.0)
        .floor()
        .max(0.0);
    if !n.is_finite() {
        // A limit so small against the room that it cannot be computed: do not move.
        return 0.0;
    }
    // The square root's rounding, either way.
    while n > 0.0 && a * n * (n + 1.0) / 2.0 > room {
        n -= 1.0;
    }
    while a * (n + 1.0) * (n + 2.0) / 2.0 <= room {
        n += 1.0;
    }
    room / (n + 1.0) + a * n / 2.0
}

#[cfg(test)]
mod tests {
    use super::stoppable_step;

    /// The distance a step `s` and its braking steps cover (`a` less each tick).
    fn travel(s: f64, a: f64) -> f64 {
        let mut total = 0.0;
        let mut step = s;
        while step > 0.0 {
            total += step;
            step -= a;
        }
        total
    }

    #[test]
    fn the_stoppable_step_is_the_largest_that_stops_within_the_room() {
        for (room, a) in [
            (0.6, 0.04),
            (0.4, 0.04),
            (1e-3, 0.04),
            (2.2, 0.0349),
            (0.05, 0.0222),
        ] {
            let s = stoppable_step(room, a);
            assert!(travel(s, a) <= room * (1.0 + 1e-9), "{room} {a}: {s}");
            assert!(
                travel(s * 1.001 + 1e-12, a) > room,
                "{room} {a}: {s} is not the largest"
            );
        }
        assert_eq!(stoppable_step(0.0, 0.04), 0.0);
        assert_eq!(stoppable_step(-0.1, 0.04), 0.0);
    }
}
