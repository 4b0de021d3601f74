//! `sensor_msgs/msg/CompressedImage`: a JPEG or PNG camera frame.

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::Result;
use crate::header::{self, header_dependencies};
use crate::message::Message;

/// Schema name of compressed camera frames.
pub const COMPRESSED_IMAGE_SCHEMA: &str = "sensor_msgs/msg/CompressedImage";

/// The `ros2msg` definition of `sensor_msgs/msg/CompressedImage`, dependencies appended.
pub const COMPRESSED_IMAGE_DEFINITION: &str = concat!(
    "\
std_msgs/Header header
string format
uint8[] data
",
    header_dependencies!()
);

/// A `sensor_msgs/msg/CompressedImage`: `format` is `jpeg` or `png`, or image_transport's
/// longer form such as `rgb8; jpeg compressed bgr8`; `data` is the encoded file.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct CompressedImage {
    /// `header.stamp` in nanoseconds.
    pub stamp_ns: i64,
    /// `header.frame_id`.
    pub frame_id: String,
    /// The compression format.
    pub format: String,
    /// The encoded image.
    pub data: Vec<u8>,
}

impl std::fmt::Debug for CompressedImage {
    // Byte dumps are useless in logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CompressedImage")
            .field("stamp_ns", &self.stamp_ns)
            .field("frame_id", &self.frame_id)
            .field("format", &self.format)
            .field("data_len", &self.data.len())
            .finish()
    }
}

impl Message for CompressedImage {
    const SCHEMA: &'static str = COMPRESSED_IMAGE_SCHEMA;
    const DEFINITION: &'static str = COMPRESSED_IMAGE_DEFINITION;

    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        header::write(&mut w, self.stamp_ns, &self.frame_id);
        w.string(&self.format);
        w.bytes(&self.data);
        w.finish()
    }

    fn decode(data: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(data)?;
        let (stamp_ns, frame_id) = header::read(&mut r)?;
        Ok(Self {
            stamp_ns,
            frame_id,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn matches_a_hand_laid_message() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(0i32.to_le_bytes()); // body 0..4 sec
        b.extend(0u32.to_le_bytes()); // 4..8 nanosec
        b.extend(4u32.to_le_bytes()); // 8..12 frame_id length
        b.extend(b"cam\0"); // 12..16
        b.extend(4u32.to_le_bytes()); // 16..20 format length
        b.extend(b"png\0"); // 20..24
        b.extend(3u32.to_le_bytes()); // 24..28 data length
        b.extend([1, 2, 3]); // 28..31
        let img = CompressedImage {
            stamp_ns: 0,
            frame_id: "cam".into(),
            format: "png".into(),
            data: vec![1, 2, 3],
        };
        assert_eq!(img.encode(), b);
        assert_eq!(CompressedImage::decode(&b).unwrap(), img);
        let err = CompressedImage::decode(&b[..b.len() - 1]).unwrap_err();
        assert_eq!(err.field, "data");
    }
}
