//! A simulated G1 on the robot link: kinematic (each joint is where it was last commanded:
//! 2 x 7 arm joints and 2 grippers), the embodiment's limits, speaking the link's datagrams
//! ([`crate::wire`]). It keeps every command it received and every limit a command broke, so
//! tests check what reached the robot: position, speed and acceleration, on every command, the
//! first included (from rest at its start pose). It can start away from home
//! ([`SimG1::start_at`]) and misbehave after a number of control ticks ([`StateFault`]: a
//! stalled, frozen, non-finite or garbled state stream).
//!
//! [`LocalSimG1`] runs it in the deployment's thread (every datagram still encoded and
//! decoded); [`SimG1::serve_udp`] runs it behind a UDP socket (`stellar sim-g1`).

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use stellar_ros2::encode_joint_state;

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::robot::{Robot, RobotObservation};
use crate::transport::{CommandTransport, JointCommand};
use crate::wire::{
    HELLO_TOPIC, MAX_DATAGRAM, STATE_TOPIC, StateLayout, command_datagram, decode_datagram,
    encode_datagram, joint_state,
};

/// Relative slack of the simulator's speed and acceleration checks (rounding of the safety
/// layer's steps).
const LIMIT_SLACK: f64 = 1e-6;

/// How the simulated G1's state stream fails, once commands of a number of control ticks
/// have arrived (commands are still applied).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateFault {
    /// No state at all (a stalled stream).
    Stall,
    /// The last state published before the fault, again and again: the same stamp and
    /// positions (a bridge repeating a stuck state).
    Freeze,
    /// A fresh stamp, but NaN for the first joint's position (a faulty encoder or bridge).
    NonFinite,
    /// A datagram on the state topic that does not decode.
    Garbled,
}

impl std::str::FromStr for StateFault {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "stall" => Ok(Self::Stall),
            "freeze" => Ok(Self::Freeze),
            "nan" => Ok(Self::NonFinite),
            "garbled" => Ok(Self::Garbled),
            other => Err(format!(
                "unknown state fault `{other}` (stall, freeze, nan or garbled)"
            )),
        }
    }
}

/// The kinematic G1.
#[derive(Debug, Clone)]
pub struct SimG1 {
    embodiment: Embodiment,
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    max_velocity: Vec<f64>,
    /// The embodiment's own acceleration limits (`None`: not checked).
    max_acceleration: Vec<Option<f64>>,
    /// The control period, seconds.
    period_s: f64,
    positions: Vec<f64>,
    /// Per joint: the stamp of its last command.
    last_stamp: Vec<Option<u64>>,
    /// Per joint: the change its last command made (0 at rest).
    last_step: Vec<f64>,
    received: Vec<JointCommand>,
    violations: Vec<String>,
    ticks: u64,
    last_tick_stamp: Option<u64>,
    /// The stamp of the last state published, and its datagram (what a frozen stream repeats).
    published: Option<(u64, Vec<u8>)>,
    fault: Option<(u64, StateFault)>,
}

impl SimG1 {
    /// A G1 of `embodiment` (validated) at rest at its home positions.
    pub fn new(embodiment: Embodiment) -> Result<Self> {
        embodiment.validate()?;
        let joints: Vec<_> = embodiment.joints().cloned().collect();
        Ok(Self {
            names: joints.iter().map(|j| j.name.clone()).collect(),
            lower: joints.iter().map(|j| j.lower).collect(),
            upper: joints.iter().map(|j| j.upper).collect(),
            max_velocity: joints.iter().map(|j| j.max_velocity).collect(),
            max_acceleration: joints.iter().map(|j| j.max_acceleration).collect(),
            period_s: 1.0 / embodiment.control_rate_hz,
            positions: joints.iter().map(|j| j.home_position()).collect(),
            last_stamp: vec![None; joints.len()],
            last_step: vec![0.0; joints.len()],
            embodiment,
            received: Vec::new(),
            violations: Vec::new(),
            ticks: 0,
            last_tick_stamp: None,
            published: None,
            fault: None,
        })
    }

    /// Starts at rest at `pose` (joint name and position; joints not named stay at home)
    /// instead of the home pose. Every name must be a joint of the embodiment, given once,
    /// every position finite and within the joint's limits; the error names the joint.
    pub fn start_at(mut self, pose: &[(String, f64)]) -> Result<Self> {
        let bad = |field: &str, message: String| Error::Config {
            origin: "start pose".into(),
            field: field.to_string(),
            message,
        };
        let mut seen = vec![false; self.names.len()];
        for (name, p) in pose {
            let i = self.names.iter().position(|n| n == name).ok_or_else(|| {
                bad(
                    name,
                    format!("the {} has no such joint", self.embodiment.name),
                )
            })?;
            if std::mem::replace(&mut seen[i], true) {
                return Err(bad(name, "is given twice".into()));
            }
            if !(p.is_finite() && self.lower[i] <= *p && *p <= self.upper[i]) {
                return Err(bad(
                    name,
                    format!("{p} is outside [{}, {}]", self.lower[i], self.upper[i]),
                ));
            }
            self.positions[i] = *p;
        }
        Ok(self)
    }

    /// Parses a start pose, `NAME=VALUE` pairs separated by commas (what `stellar sim-g1
    /// --start-pose` takes); the error names the pair.
    pub fn parse_pose(text: &str) -> Result<Vec<(String, f64)>> {
        text.split(',')
            .map(str::trim)
            .filter(|p| !p.is_empty())
            .map(|pair| {
                let bad = |message: &str| Error::Config {
                    origin: "start pose".into(),
                    field: pair.to_string(),
                    message: message.to_string(),
                };
                let (name, value) = pair
                    .split_once('=')
                    .ok_or_else(|| bad("is not NAME=VALUE"))?;
                let value: f64 = value
                    .trim()
                    .parse()
                    .map_err(|_| bad("the value is not a number"))?;
                Ok((name.trim().to_string(), value))
            })
            .collect()
    }

    /// Stops publishing the state once commands of `ticks` distinct stamps (control ticks)
    /// have arrived; commands are still applied. Same as `fault_after(ticks, Stall)`.
    pub fn stall_after(self, ticks: u64) -> Self {
        self.fault_after(ticks, StateFault::Stall)
    }

    /// Publishes its state with `fault` once commands of `ticks` distinct stamps (control
    /// ticks) have arrived; commands are still applied.
    pub fn fault_after(mut self, ticks: u64, fault: StateFault) -> Self {
        self.fault = Some((ticks, fault));
        self
    }

    /// The state fault in effect now, if any.
    pub fn active_fault(&self) -> Option<StateFault> {
        self.fault.and_then(|(n, f)| (self.ticks >= n).then_some(f))
    }

    /// Whether the state is no longer published.
    pub fn is_stalled(&self) -> bool {
        self.active_fault() == Some(StateFault::Stall)
    }

    /// Every command received, in order (kept for the whole run: a simulator for tests and
    /// demos, not a long-lived service).
    pub fn received(&self) -> &[JointCommand] {
        &self.received
    }

    /// Every limit a received command broke (position, speed, acceleration, stamp order,
    /// unknown joint), in order: what the safety layer must never let through.
    pub fn violations(&self) -> &[String] {
        &self.violations
    }

    /// Joint positions, embodiment order.
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }

    /// Control ticks seen (distinct command stamps).
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Handles one datagram: a command is applied (a position outside the limits is
    /// recorded as a violation and clamped, as the robot's own protection would); returns the
    /// state datagram to answer with (none while stalled).
    pub fn handle(&mut self, datagram: &[u8]) -> Result<Option<Vec<u8>>> {
        let (topic, message) = decode_datagram(datagram)?;
        if topic != HELLO_TOPIC {
            if !self.embodiment.groups.iter().any(|g| g.topic == topic) {
                return Err(Error::Transport(format!(
                    "the G1 has no command topic `{topic}`"
                )));
            }
            let msg = joint_state(topic, message)?;
            // A negative stamp is no time: the oldest there is.
            let stamp = u64::try_from(msg.stamp_ns).unwrap_or(0);
            self.apply(topic, stamp, &msg.name, &msg.position);
            self.received.push(JointCommand {
                topic: topic.to_string(),
                stamp_ns: stamp,
                names: msg.name,
                positions: msg.position,
            });
        }
        self.reply()
    }

    /// The state datagram to answer with, as the active fault has it.
    fn reply(&mut self) -> Result<Option<Vec<u8>>> {
        match self.active_fault() {
            None => self.publish(&self.positions.clone()).map(Some),
            Some(StateFault::Stall) => Ok(None),
            Some(StateFault::Freeze) => match &self.published {
                Some((_, datagram)) => Ok(Some(datagram.clone())),
                None => self.publish(&self.positions.clone()).map(Some),
            },
            Some(StateFault::NonFinite) => {
                let mut positions = self.positions.clone();
                positions[0] = f64::NAN;
                self.publish(&positions).map(Some)
            }
            // The state topic, then a CDR message cut off after its encapsulation header.
            Some(StateFault::Garbled) => encode_datagram(STATE_TOPIC, &[0, 1, 0, 0, 7]).map(Some),
        }
    }

    /// The state as a datagram on [`STATE_TOPIC`], on the robot's clock: the stamp of the
    /// last command it applied (the kinematic G1 moves only when commanded), and never one it
    /// already published (each state is a new reading, as a real robot stamps them).
    fn publish(&mut self, positions: &[f64]) -> Result<Vec<u8>> {
        let after_last = self
            .published
            .as_ref()
            .map_or(0, |(s, _)| s.saturating_add(1));
        let stamp = self.last_tick_stamp.unwrap_or(0).max(after_last);
        let cdr = encode_joint_state(stamp, "", &self.names, positions);
        let datagram = encode_datagram(STATE_TOPIC, &cdr)?;
        self.published = Some((stamp, datagram.clone()));
        Ok(datagram)
    }

    /// Applies one command, checking it against the limits. Each command's step counts from
    /// the joint's last position, the first one's from rest at the start pose one control
    /// period before it: its speed is the step over the time since the joint's last command
    /// (at most a period: the robot reaches a target within one), its acceleration the change
    /// of step over a period squared (the control rate's trajectory the safety layer limits).
    fn apply(&mut self, topic: &str, stamp: u64, names: &[String], positions: &[f64]) {
        if self.last_tick_stamp != Some(stamp) {
            self.last_tick_stamp = Some(stamp);
            self.ticks += 1;
        }
        if names.len() != positions.len() {
            self.violations.push(format!(
                "`{topic}` at {stamp}: {} names, {} positions",
                names.len(),
                positions.len()
            ));
            return;
        }
        for (name, &p) in names.iter().zip(positions) {
            let Some(i) = self.names.iter().position(|n| n == name) else {
                self.violations
                    .push(format!("`{topic}` at {stamp}: unknown joint `{name}`"));
                continue;
            };
            if !p.is_finite() || p < self.lower[i] || p > self.upper[i] {
                self.violations.push(format!(
                    "`{name}` at {stamp}: position {p} outside [{}, {}]",
                    self.lower[i], self.upper[i]
                ));
            }
            let p = if p.is_finite() {
                p.clamp(self.lower[i], self.upper[i])
            } else {
                self.positions[i]
            };
            let dt = match self.last_stamp[i] {
                None => Some(self.period_s),
                Some(before) if stamp > before => {
                    Some(((stamp - before) as f64 * 1e-9).min(self.period_s))
                }
                Some(before) => {
                    self.violations.push(format!(
                        "`{name}` at {stamp}: not after its last command at {before}"
                    ));
                    None
                }
            };
            let step = p - self.positions[i];
            if let Some(dt) = dt {
                let v = step.abs() / dt;
                if v > self.max_velocity[i] * (1.0 + LIMIT_SLACK) {
                    self.violations.push(format!(
                        "`{name}` at {stamp}: speed {v} above {}",
                        self.max_velocity[i]
                    ));
                }
                if let Some(a_max) = self.max_acceleration[i] {
                    let a = (step - self.last_step[i]).abs() / (self.period_s * self.period_s);
                    if a > a_max * (1.0 + LIMIT_SLACK) {
                        self.violations.push(format!(
                            "`{name}` at {stamp}: acceleration {a} above {a_max}"
                        ));
                    }
                }
                self.last_stamp[i] = Some(stamp);
                self.last_step[i] = step;
            }
            self.positions[i] = p;
        }
    }

    /// Serves the link on `socket` until `stop` is set: answers every datagram with the state
    /// (to its sender), as its fault has it. A bad datagram is reported on stderr and skipped.
    /// Returns the simulator (what it received) when stopped.
    pub fn serve_udp(mut self, socket: UdpSocket, stop: &Arc<AtomicBool>) -> Result<Self> {
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|e| Error::Transport(format!("UDP socket: {e}")))?;
        let mut buf = vec![0u8; MAX_DATAGRAM];
        while !stop.load(Ordering::SeqCst) {
            let (n, from): (usize, SocketAddr) = match socket.recv_from(&mut buf) {
                Ok(got) => got,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            // A signal (the SIGTERM that stops it): look at `stop`.
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(Error::Transport(format!("UDP receive: {e}"))),
            };
            match self.handle(&buf[..n]) {
                Ok(Some(reply)) => {
                    socket
                        .send_to(&reply, from)
                        .map_err(|e| Error::Transport(format!("UDP send to {from}: {e}")))?;
                }
                Ok(None) => {}
                Err(e) => eprintln!("sim-g1: datagram from {from} skipped: {e}"),
            }
        }
        Ok(self)
    }
}

/// The kinematic G1 in the deployment's thread: every command goes to it as a datagram and
/// its answers come back the same way, at once (deterministic, for tests on a stepped
/// clock).
#[derive(Debug)]
pub struct LocalSimG1 {
    sim: SimG1,
    layout: StateLayout,
    pending: Option<Vec<u8>>,
}

impl LocalSimG1 {
    /// The link to `sim`.
    pub fn new(sim: SimG1) -> Self {
        let layout = StateLayout::of(&sim.embodiment);
        Self {
            sim,
            layout,
            pending: None,
        }
    }

    /// The simulator behind the link.
    pub fn sim(&self) -> &SimG1 {
        &self.sim
    }
}

impl CommandTransport for LocalSimG1 {
    fn send(&mut self, command: &JointCommand) -> Result<()> {
        let reply = self.sim.handle(&command_datagram(command)?)?;
        if reply.is_some() {
            self.pending = reply;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

impl Robot for LocalSimG1 {
    fn start_episode(&mut self, _seed: u64) -> Result<Option<RobotObservation>> {
        self.pending = self.sim.handle(&encode_datagram(HELLO_TOPIC, &[])?)?;
        self.poll()
    }

    fn poll(&mut self) -> Result<Option<RobotObservation>> {
        match self.pending.take() {
            Some(bytes) => self.layout.observation(&bytes),
            None => Ok(None),
        }
    }

    fn state_names(&self) -> Vec<String> {
        self.layout.names().to_vec()
    }
}
