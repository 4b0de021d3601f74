//! ROS 2 messages on the wire: the one CDR codec of the workspace.
//!
//! ROS 2 (and so rosbag2 and MCAP's `ros2` profile) serialises messages as OMG CDR (XCDR1):
//! a 4-byte encapsulation header, then the fields in declaration order, each primitive aligned
//! to its own size counted from the byte after the header. [`cdr`] holds the reader and
//! writer; one file per message type holds its struct, its schema name and `ros2msg`
//! definition (with the definitions it depends on appended, as rosbag2 and MCAP store them),
//! and its encode / decode:
//!
//! - [`JointState`] (`sensor_msgs/msg/JointState`): robot state and joint commands;
//! - [`StringMsg`] (`std_msgs/msg/String`): the instruction topic;
//! - [`Image`] (`sensor_msgs/msg/Image`): raw camera frames;
//! - [`CompressedImage`] (`sensor_msgs/msg/CompressedImage`): JPEG / PNG camera frames.
//!
//! Decoding reads both byte orders; encoding writes little-endian, as every ROS 2 middleware
//! on x86 and ARM does. A malformed message is a [`DecodeError`] naming the field.

pub mod cdr;
mod compressed_image;
mod error;
mod header;
mod image;
mod joint_state;
mod message;
mod string;

pub use compressed_image::{COMPRESSED_IMAGE_DEFINITION, COMPRESSED_IMAGE_SCHEMA, CompressedImage};
pub use error::{DecodeError, Result};
pub use image::{IMAGE_DEFINITION, IMAGE_SCHEMA, Image};
pub use joint_state::{
    JOINT_STATE_DEFINITION, JOINT_STATE_SCHEMA, JointState, decode_joint_state, encode_joint_state,
};
pub use message::{MESSAGE_ENCODING, Message, SCHEMA_ENCODING};
pub use string::{STRING_DEFINITION, STRING_SCHEMA, StringMsg, decode_string};
