//! `sensor_msgs/msg/JointState`: measured joint state, and joint position commands.

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::Result;
use crate::header::{self, header_dependencies};
use crate::message::Message;

/// Schema name of joint states and commands.
pub const JOINT_STATE_SCHEMA: &str = "sensor_msgs/msg/JointState";

/// The `ros2msg` definition of `sensor_msgs/msg/JointState`, dependencies appended.
pub const JOINT_STATE_DEFINITION: &str = concat!(
    "\
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
",
    header_dependencies!()
);

/// A `sensor_msgs/msg/JointState`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointState {
    /// `header.stamp` in nanoseconds.
    pub stamp_ns: i64,
    /// `header.frame_id`.
    pub frame_id: String,
    /// Joint names (may be empty).
    pub name: Vec<String>,
    /// Joint positions.
    pub position: Vec<f64>,
    /// Joint velocities (may be empty).
    pub velocity: Vec<f64>,
    /// Joint efforts (may be empty).
    pub effort: Vec<f64>,
}

impl Message for JointState {
    const SCHEMA: &'static str = JOINT_STATE_SCHEMA;
    const DEFINITION: &'static str = JOINT_STATE_DEFINITION;

    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        header::write(&mut w, self.stamp_ns, &self.frame_id);
        w.string_seq(&self.name);
        w.f64_seq(&self.position);
        w.f64_seq(&self.velocity);
        w.f64_seq(&self.effort);
        w.finish()
    }

    fn decode(data: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(data)?;
        let (stamp_ns, frame_id) = header::read(&mut r)?;
        Ok(Self {
            stamp_ns,
            frame_id,
            name: r.string_seq("name")?,
            position: r.f64_seq("position")?,
            velocity: r.f64_seq("velocity")?,
            effort: r.f64_seq("effort")?,
        })
    }
}

/// Decodes a CDR-serialised `sensor_msgs/msg/JointState` (the form `stellar-mcap` exported).
pub fn decode_joint_state(data: &[u8]) -> Result<JointState> {
    JointState::decode(data)
}

/// Serialises a position command: `header.stamp = stamp_ns`, the frame, names and positions,
/// empty velocity and effort (the form `stellar-robot` exported).
pub fn encode_joint_state(
    stamp_ns: u64,
    frame_id: &str,
    names: &[String],
    positions: &[f64],
) -> Vec<u8> {
    JointState {
        stamp_ns: i64::try_from(stamp_ns).unwrap_or(i64::MAX),
        frame_id: frame_id.to_string(),
        name: names.to_vec(),
        position: positions.to_vec(),
        velocity: Vec::new(),
        effort: Vec::new(),
    }
    .encode()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A JointState laid out by hand from the XCDR1 rules (header, then body offsets).
    fn hand_encoded() -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        b.extend(7i32.to_le_bytes()); // body 0..4 sec
        b.extend(5u32.to_le_bytes()); // 4..8 nanosec
        b.extend(2u32.to_le_bytes()); // 8..12 frame_id length (incl. NUL)
        b.extend(b"w\0"); // 12..14
        b.extend([0, 0]); // pad to 16
        b.extend(1u32.to_le_bytes()); // 16..20 one name
        b.extend(3u32.to_le_bytes()); // 20..24 length 3
        b.extend(b"j1\0"); // 24..27
        b.push(0); // pad to 28
        b.extend(1u32.to_le_bytes()); // 28..32 one position
        b.extend(1.5f64.to_le_bytes()); // 32..40 (already 8-aligned)
        b.extend(0u32.to_le_bytes()); // 40..44 no velocity
        b.extend(0u32.to_le_bytes()); // 44..48 no effort
        b
    }

    #[test]
    fn encodes_and_decodes_a_hand_laid_message() {
        let got = encode_joint_state(7_000_000_005, "w", &["j1".to_string()], &[1.5]);
        assert_eq!(got, hand_encoded());
        let m = decode_joint_state(&hand_encoded()).unwrap();
        assert_eq!(m.stamp_ns, 7_000_000_005);
        assert_eq!(m.frame_id, "w");
        assert_eq!(m.name, vec!["j1".to_string()]);
        assert_eq!(m.position, vec![1.5]);
        assert!(m.velocity.is_empty() && m.effort.is_empty());
    }

    #[test]
    fn float64_is_padded_to_eight_bytes_of_body() {
        // Body: sec 0..4, nanosec 4..8, frame length 8..12, "abcd\0" 12..17, pad to 20,
        // names count 20..24, positions count 24..28, 4 bytes of padding, the f64 at 32.
        let got = encode_joint_state(0, "abcd", &[], &[2.0]);
        let body = &got[4..];
        assert_eq!(&body[8..12], &5u32.to_le_bytes());
        assert_eq!(&body[12..17], b"abcd\0");
        assert_eq!(&body[24..28], &1u32.to_le_bytes());
        assert_eq!(&body[28..32], &[0, 0, 0, 0]);
        assert_eq!(&body[32..40], &2.0f64.to_le_bytes());
        assert_eq!(body.len(), 48);
    }

    #[test]
    fn round_trip_with_velocity_and_effort() {
        let m = JointState {
            stamp_ns: 1_700_000_000_123_456_789,
            frame_id: "base".into(),
            name: vec!["a".into(), "bb".into()],
            position: vec![0.1, -2.5],
            velocity: vec![1.0, 2.0],
            effort: vec![-0.0, 3.25],
        };
        assert_eq!(JointState::decode(&m.encode()).unwrap(), m);
    }

    #[test]
    fn truncated_message_names_the_field() {
        let b = hand_encoded();
        assert_eq!(decode_joint_state(&b[..38]).unwrap_err().field, "position");
        assert_eq!(decode_joint_state(&b[..30]).unwrap_err().field, "name[0]");
    }

    #[test]
    fn absurd_sequence_length_is_rejected_without_allocating() {
        let mut b = hand_encoded();
        b[4 + 16..4 + 20].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = decode_joint_state(&b).unwrap_err();
        assert_eq!(err.field, "name");
        assert!(err.message.contains("exceeds"), "{}", err.message);
    }
}
