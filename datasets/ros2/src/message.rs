//! What every message type offers: its schema name and definition, encode and decode.

use crate::error::Result;

/// MCAP `message_encoding` of CDR-serialised ROS 2 messages.
pub const MESSAGE_ENCODING: &str = "cdr";
/// MCAP schema encoding of ROS 2 `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// A ROS 2 message type with its CDR form.
pub trait Message: Sized {
    /// Schema name as rosbag2 and MCAP store it, e.g. `sensor_msgs/msg/JointState`.
    const SCHEMA: &'static str;
    /// The `ros2msg` definition, dependencies appended after `===` separator lines.
    const DEFINITION: &'static str;

    /// Serialises the message (little-endian CDR with its encapsulation header).
    fn encode(&self) -> Vec<u8>;

    /// Deserialises a CDR message of either byte order.
    fn decode(data: &[u8]) -> Result<Self>;
}
