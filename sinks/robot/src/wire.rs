//! The robot link's datagrams: one ROS 2 message (CDR) per datagram, tagged with its topic,
//! as a ROS 2 bridge forwards them. Commands are `sensor_msgs/msg/JointState` on the
//! embodiment's command topics; the robot answers with `sensor_msgs/msg/JointState` on
//! [`STATE_TOPIC`].
//!
//! Layout: topic length (u16, little-endian), the topic (UTF-8), the CDR message.

use std::collections::BTreeMap;

use stellar_ros2::{JointState, decode_joint_state, encode_joint_state};

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::robot::RobotObservation;
use crate::transport::JointCommand;

/// Topic of the robot's joint state.
pub const STATE_TOPIC: &str = "/joint_states";
/// Topic of the hello a client sends to be answered with the state (empty message).
pub const HELLO_TOPIC: &str = "/stellar/hello";
/// Largest datagram either side sends or accepts.
pub const MAX_DATAGRAM: usize = 64 * 1024;

/// One datagram: `topic` and its message.
pub fn encode_datagram(topic: &str, message: &[u8]) -> Result<Vec<u8>> {
    let len = u16::try_from(topic.len())
        .map_err(|_| Error::Transport(format!("topic `{topic}` is longer than 65535 bytes")))?;
    let mut out = Vec::with_capacity(2 + topic.len() + message.len());
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(topic.as_bytes());
    out.extend_from_slice(message);
    if out.len() > MAX_DATAGRAM {
        return Err(Error::Transport(format!(
            "a datagram on `{topic}` has {} bytes, more than {MAX_DATAGRAM}",
            out.len()
        )));
    }
    Ok(out)
}

/// The topic and message of a datagram.
pub fn decode_datagram(data: &[u8]) -> Result<(&str, &[u8])> {
    let bad = |m: &str| Error::Transport(format!("datagram of {} bytes: {m}", data.len()));
    let (len, rest) = data
        .split_first_chunk::<2>()
        .ok_or_else(|| bad("shorter than its topic length"))?;
    let len = usize::from(u16::from_le_bytes(*len));
    if rest.len() < len {
        return Err(bad("shorter than its topic"));
    }
    let (topic, message) = rest.split_at(len);
    let topic = std::str::from_utf8(topic).map_err(|_| bad("topic is not UTF-8"))?;
    Ok((topic, message))
}

/// A joint command as a datagram.
pub fn command_datagram(command: &JointCommand) -> Result<Vec<u8>> {
    let cdr = encode_joint_state(command.stamp_ns, "", &command.names, &command.positions);
    encode_datagram(&command.topic, &cdr)
}

/// Decodes a JointState message, naming the topic in errors.
pub fn joint_state(topic: &str, message: &[u8]) -> Result<JointState> {
    decode_joint_state(message).map_err(|e| Error::Transport(format!("`{topic}`: {e}")))
}

/// Puts a robot's joint state into the policy's state layout (the embodiment's action layout
/// order): every joint of the layout must be in the message.
#[derive(Clone, Debug)]
pub struct StateLayout {
    names: Vec<String>,
}

impl StateLayout {
    /// The layout of `embodiment`'s action vector.
    pub fn of(embodiment: &Embodiment) -> Self {
        Self {
            names: embodiment.action_layout.clone(),
        }
    }

    /// The joint names, in state order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The observation in a datagram from the robot: `None` for a datagram on another topic;
    /// [`Error::BadState`] for one that does not decode, lacks a joint of the layout, or has
    /// a non-finite position on any joint (the robot's state cannot be trusted then).
    pub fn observation(&self, datagram: &[u8]) -> Result<Option<RobotObservation>> {
        let bad = |e: Error| match e {
            Error::Transport(m) => Error::BadState(m),
            other => other,
        };
        let (topic, message) = decode_datagram(datagram).map_err(bad)?;
        if topic != STATE_TOPIC {
            return Ok(None);
        }
        let msg = joint_state(topic, message).map_err(bad)?;
        let state = self.state(&msg).map_err(bad)?;
        if let Some((n, v)) = msg
            .name
            .iter()
            .zip(&msg.position)
            .find(|(_, v)| !v.is_finite())
        {
            return Err(Error::BadState(format!(
                "`{STATE_TOPIC}`: joint `{n}` has non-finite position {v}"
            )));
        }
        Ok(Some(RobotObservation {
            // A negative stamp is no time at all: the oldest, so it never counts as fresh.
            stamp_ns: u64::try_from(msg.stamp_ns).unwrap_or(0),
            state,
            pose: msg.name.into_iter().zip(msg.position).collect(),
            success: false,
            done: false,
        }))
    }

    /// The state vector of a joint state message; an error names a missing joint or a
    /// non-finite position.
    pub fn state(&self, msg: &JointState) -> Result<Vec<f32>> {
        if msg.position.len() != msg.name.len() {
            return Err(Error::Transport(format!(
                "`{STATE_TOPIC}`: {} names but {} positions",
                msg.name.len(),
                msg.position.len()
            )));
        }
        let by_name: BTreeMap<&str, f64> = msg
            .name
            .iter()
            .map(String::as_str)
            .zip(msg.position.iter().copied())
            .collect();
        self.names
            .iter()
            .map(|n| match by_name.get(n.as_str()) {
                Some(v) if v.is_finite() => Ok(*v as f32),
                Some(v) => Err(Error::Transport(format!(
                    "`{STATE_TOPIC}`: joint `{n}` has non-finite position {v}"
                ))),
                None => Err(Error::Transport(format!(
                    "`{STATE_TOPIC}`: no position for joint `{n}`"
                ))),
            })
            .collect()
    }
}
