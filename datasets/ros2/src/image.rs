//! `sensor_msgs/msg/Image`: a raw camera frame.

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::Result;
use crate::header::{self, header_dependencies};
use crate::message::Message;

/// Schema name of raw camera frames.
pub const IMAGE_SCHEMA: &str = "sensor_msgs/msg/Image";

/// The `ros2msg` definition of `sensor_msgs/msg/Image`, dependencies appended.
pub const IMAGE_DEFINITION: &str = concat!(
    "\
std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
",
    header_dependencies!()
);

/// A `sensor_msgs/msg/Image`. The pixel layout is the sender's: `encoding` (e.g. `rgb8`,
/// `bgr8`, `mono8`) says what a pixel is, `step` is the row length in bytes (at least
/// `width` pixels, possibly padded). Checking them is the reader's job.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Image {
    /// `header.stamp` in nanoseconds.
    pub stamp_ns: i64,
    /// `header.frame_id`.
    pub frame_id: String,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding, as in ROS's `sensor_msgs/image_encodings.hpp`.
    pub encoding: String,
    /// Byte order of multi-byte pixel values (0: little-endian).
    pub is_bigendian: u8,
    /// Row length in bytes.
    pub step: u32,
    /// `height * step` bytes of pixels.
    pub data: Vec<u8>,
}

impl std::fmt::Debug for Image {
    // Pixel dumps are useless in logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Image")
            .field("stamp_ns", &self.stamp_ns)
            .field("frame_id", &self.frame_id)
            .field("height", &self.height)
            .field("width", &self.width)
            .field("encoding", &self.encoding)
            .field("step", &self.step)
            .field("data_len", &self.data.len())
            .finish()
    }
}

impl Message for Image {
    const SCHEMA: &'static str = IMAGE_SCHEMA;
    const DEFINITION: &'static str = IMAGE_DEFINITION;

    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        header::write(&mut w, self.stamp_ns, &self.frame_id);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(&self.data);
        w.finish()
    }

    fn decode(data: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(data)?;
        let (stamp_ns, frame_id) = header::read(&mut r)?;
        Ok(Self {
            stamp_ns,
            frame_id,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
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
        b.extend(1i32.to_le_bytes()); // body 0..4 sec
        b.extend(2u32.to_le_bytes()); // 4..8 nanosec
        b.extend(1u32.to_le_bytes()); // 8..12 frame_id: empty, just the NUL
        b.push(0); // 12
        b.extend([0, 0, 0]); // pad to 16
        b.extend(1u32.to_le_bytes()); // 16..20 height
        b.extend(2u32.to_le_bytes()); // 20..24 width
        b.extend(6u32.to_le_bytes()); // 24..28 encoding length (incl. NUL)
        b.extend(b"mono8\0"); // 28..34
        b.push(0); // 34 is_bigendian
        b.push(0); // pad to 36
        b.extend(2u32.to_le_bytes()); // 36..40 step
        b.extend(2u32.to_le_bytes()); // 40..44 data length
        b.extend([9, 8]); // 44..46 data
        let img = Image {
            stamp_ns: 1_000_000_002,
            frame_id: String::new(),
            height: 1,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 2,
            data: vec![9, 8],
        };
        assert_eq!(img.encode(), b);
        assert_eq!(Image::decode(&b).unwrap(), img);
        assert_eq!(Image::decode(&b[..b.len() - 1]).unwrap_err().field, "data");
    }
}
