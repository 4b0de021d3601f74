//! A simulated G1 on the robot link: kinematic (each joint is where it was last commanded:
//! 2 x 7 arm joints and 2 grippers), the embodiment's limits, speaking the link's datagrams
//! ([`crate::wire`]). It keeps every command it received and every limit a command broke, so
//! tests check what reached the robot; it can stop publishing its state after a number of
//! control ticks (a stalled observation stream).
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

/// Relative slack of the simulator's velocity check (rounding of the safety layer's steps).
const VELOCITY_SLACK: f64 = 1e-6;

/// The kinematic G1.
#[derive(Debug, Clone)]
pub struct SimG1 {
    embodiment: Embodiment,
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    max_velocity: Vec<f64>,
    positions: Vec<f64>,
    /// Per joint: the stamp of its last command.
    last_stamp: Vec<Option<u64>>,
    received: Vec<JointCommand>,
    violations: Vec<String>,
    ticks: u64,
    last_tick_stamp: Option<u64>,
    stall_after: Option<u64>,
}

impl SimG1 {
    /// A G1 of `embodiment` (validated) at its home positions.
    pub fn new(embodiment: Embodiment) -> Result<Self> {
        embodiment.validate()?;
        let joints: Vec<_> = embodiment.joints().cloned().collect();
        Ok(Self {
            names: joints.iter().map(|j| j.name.clone()).collect(),
            lower: joints.iter().map(|j| j.lower).collect(),
            upper: joints.iter().map(|j| j.upper).collect(),
            max_velocity: joints.iter().map(|j| j.max_velocity).collect(),
            positions: joints.iter().map(|j| j.home_position()).collect(),
            last_stamp: vec![None; joints.len()],
            embodiment,
            received: Vec::new(),
            violations: Vec::new(),
            ticks: 0,
            last_tick_stamp: None,
            stall_after: None,
        })
    }

    /// Stops publishing the state once commands of `ticks` distinct stamps (control ticks)
    /// have arrived; commands are still applied.
    pub fn stall_after(mut self, ticks: u64) -> Self {
        self.stall_after = Some(ticks);
        self
    }

    /// Whether the state is no longer published.
    pub fn is_stalled(&self) -> bool {
        self.stall_after.is_some_and(|n| self.ticks >= n)
    }

    /// Every command received, in order (kept for the whole run: a simulator for tests and
    /// demos, not a long-lived service).
    pub fn received(&self) -> &[JointCommand] {
        &self.received
    }

    /// Every limit a received command broke (position, velocity, unknown joint), in order:
    /// what the safety layer must never let through.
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
    /// state datagram to answer with, unless stalled.
    pub fn handle(&mut self, datagram: &[u8]) -> Result<Option<Vec<u8>>> {
        let (topic, message) = decode_datagram(datagram)?;
        if topic != HELLO_TOPIC {
            if !self.embodiment.groups.iter().any(|g| g.topic == topic) {
                return Err(Error::Transport(format!(
                    "the G1 has no command topic `{topic}`"
                )));
            }
            let msg = joint_state(topic, message)?;
            let stamp = u64::try_from(msg.stamp_ns).unwrap_or(0);
            self.apply(topic, stamp, &msg.name, &msg.position);
            self.received.push(JointCommand {
                topic: topic.to_string(),
                stamp_ns: stamp,
                names: msg.name,
                positions: msg.position,
            });
        }
        if self.is_stalled() {
            return Ok(None);
        }
        self.state_datagram().map(Some)
    }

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
            if let Some(before) = self.last_stamp[i]
                && stamp > before
            {
                let dt = (stamp - before) as f64 * 1e-9;
                let v = (p - self.positions[i]).abs() / dt;
                if v > self.max_velocity[i] * (1.0 + VELOCITY_SLACK) {
                    self.violations.push(format!(
                        "`{name}` at {stamp}: speed {v} above {}",
                        self.max_velocity[i]
                    ));
                }
            }
            self.last_stamp[i] = Some(stamp);
            self.positions[i] = p;
        }
    }

    /// The state as a datagram on [`STATE_TOPIC`], stamped with the last command's stamp.
    pub fn state_datagram(&self) -> Result<Vec<u8>> {
        let stamp = self.last_tick_stamp.unwrap_or(0);
        let cdr = encode_joint_state(stamp, "", &self.names, &self.positions);
        encode_datagram(STATE_TOPIC, &cdr)
    }

    /// Serves the link on `socket` until `stop` is set: answers every datagram with the state
    /// (to its sender), unless stalled. A bad datagram is reported on stderr and skipped.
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
        let Some(bytes) = self.pending.take() else {
            return Ok(None);
        };
        let (topic, message) = decode_datagram(&bytes)?;
        let msg = joint_state(topic, message)?;
        Ok(Some(RobotObservation {
            stamp_ns: u64::try_from(msg.stamp_ns).unwrap_or(0),
            state: self.layout.state(&msg)?,
            success: false,
            done: false,
        }))
    }

    fn state_names(&self) -> Vec<String> {
        self.layout.names().to_vec()
    }
}
