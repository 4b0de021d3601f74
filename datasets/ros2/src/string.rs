//! `std_msgs/msg/String`: the instruction topic.

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::Result;
use crate::message::Message;

/// Schema name of an instruction topic.
pub const STRING_SCHEMA: &str = "std_msgs/msg/String";

/// The `ros2msg` definition of `std_msgs/msg/String`.
pub const STRING_DEFINITION: &str = "string data\n";

/// A `std_msgs/msg/String`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

impl Message for StringMsg {
    const SCHEMA: &'static str = STRING_SCHEMA;
    const DEFINITION: &'static str = STRING_DEFINITION;

    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.string(&self.data);
        w.finish()
    }

    fn decode(data: &[u8]) -> Result<Self> {
        Ok(Self {
            data: CdrReader::new(data)?.string("data")?,
        })
    }
}

/// Decodes a CDR-serialised `std_msgs/msg/String` to its text.
pub fn decode_string(data: &[u8]) -> Result<String> {
    StringMsg::decode(data).map(|m| m.data)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn decodes_a_hand_laid_string() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(6u32.to_le_bytes());
        b.extend(b"hello\0");
        assert_eq!(decode_string(&b).unwrap(), "hello");
        let msg = StringMsg {
            data: "hello".into(),
        };
        assert_eq!(msg.encode(), b);
        assert!(decode_string(&[1, 2]).is_err());
    }

    #[test]
    fn missing_nul_and_bad_utf8_name_the_field() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(3u32.to_le_bytes());
        b.extend(b"abc");
        assert!(decode_string(&b).unwrap_err().message.contains("NUL"));
        let mut b = vec![0, 1, 0, 0];
        b.extend(3u32.to_le_bytes());
        b.extend([0xff, 0xfe, 0]);
        let err = decode_string(&b).unwrap_err();
        assert_eq!(err.field, "data");
        assert!(err.message.contains("UTF-8"));
    }
}
