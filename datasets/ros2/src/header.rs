//! `std_msgs/Header` (with its `builtin_interfaces/Time`), which every message here starts
//! with. Messages keep it flat, as `stamp_ns` and `frame_id`.

use crate::cdr::{CdrReader, CdrWriter};
use crate::error::Result;

/// The definitions a message with a header depends on, in the concatenated `ros2msg` form
/// (a macro, so that `concat!` can append it to each message's own definition).
macro_rules! header_dependencies {
    () => {
        "\
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"
    };
}
pub(crate) use header_dependencies;

const NS: i64 = 1_000_000_000;

/// Reads `header.stamp` (as nanoseconds) and `header.frame_id`.
pub(crate) fn read(r: &mut CdrReader<'_>) -> Result<(i64, String)> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok((i64::from(sec) * NS + i64::from(nanosec), frame_id))
}

/// Writes a header; a stamp beyond `int32` seconds (year 2038) saturates.
pub(crate) fn write(w: &mut CdrWriter, stamp_ns: i64, frame_id: &str) {
    let sec = stamp_ns.div_euclid(NS);
    let sec = i32::try_from(sec).unwrap_or(if sec < 0 { i32::MIN } else { i32::MAX });
    w.i32(sec);
    // rem_euclid is in 0..1e9, so it fits.
    w.u32(stamp_ns.rem_euclid(NS) as u32);
    w.string(frame_id);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn negative_stamps_use_a_non_negative_nanosecond_part() {
        let mut w = CdrWriter::new();
        write(&mut w, -1, "f");
        let b = w.finish();
        assert_eq!(&b[4..8], &(-1i32).to_le_bytes());
        assert_eq!(&b[8..12], &999_999_999u32.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(read(&mut r).unwrap(), (-1, "f".to_string()));
    }
}
