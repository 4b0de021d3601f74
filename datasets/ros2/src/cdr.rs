//! The CDR (OMG XCDR1) reader and writer that every message type is built on.
//!
//! Layout: a 4-byte encapsulation header (`00 01 00 00` little-endian CDR, `00 00 00 00`
//! big-endian), then the fields. Every primitive is aligned to its own size, counted from the
//! byte after the header. A string is a `u32` length that counts the trailing NUL, the bytes,
//! then the NUL; a sequence is a `u32` count followed by the elements.

use crate::error::{DecodeError, Result};

/// Encapsulation header of little-endian plain CDR, the one the writer emits.
pub const LITTLE_ENDIAN_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Cursor over a CDR message.
#[derive(Debug)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Reads the encapsulation header; only plain CDR (either byte order) is accepted.
    pub fn new(data: &'a [u8]) -> Result<Self> {
        let field = "encapsulation header";
        let header = data.get(..4).ok_or_else(|| {
            DecodeError::new(
                field,
                format!(
                    "message is {} bytes, shorter than the 4-byte header",
                    data.len()
                ),
            )
        })?;
        let little = match (header[0], header[1]) {
            (0, 1) => true,
            (0, 0) => false,
            (a, b) => {
                return Err(DecodeError::new(
                    field,
                    format!("unsupported encapsulation kind {a:#04x} {b:#04x} (only plain CDR)"),
                ));
            }
        };
        Ok(Self {
            body: &data[4..],
            pos: 0,
            little,
        })
    }

    /// True for a little-endian message.
    pub fn is_little_endian(&self) -> bool {
        self.little
    }

    fn take(&mut self, field: &str, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.body.len());
        match end {
            Some(end) => {
                let s = &self.body[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(DecodeError::new(
                field,
                format!(
                    "message ends after {} body bytes, {n} more needed at offset {}",
                    self.body.len(),
                    self.pos
                ),
            )),
        }
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N]> {
        self.pos = self.pos.div_ceil(N) * N;
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(field, N)?);
        Ok(out)
    }

    /// A `uint8` (or `bool`, `byte`, `char`).
    pub fn u8(&mut self, field: &str) -> Result<u8> {
        Ok(self.array::<1>(field)?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self, field: &str) -> Result<u32> {
        let b = self.array::<4>(field)?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// An `int32`.
    pub fn i32(&mut self, field: &str) -> Result<i32> {
        let b = self.array::<4>(field)?;
        Ok(if self.little {
            i32::from_le_bytes(b)
        } else {
            i32::from_be_bytes(b)
        })
    }

    /// A `float64`.
    pub fn f64(&mut self, field: &str) -> Result<f64> {
        let b = self.array::<8>(field)?;
        Ok(if self.little {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// A sequence length, checked against the bytes left so that a corrupt count cannot make
    /// the decoder allocate gigabytes (`min_elem`: the smallest encoded element, in bytes).
    pub fn count(&mut self, field: &str, min_elem: usize) -> Result<usize> {
        let n = self.u32(field)? as usize;
        let left = self.body.len().saturating_sub(self.pos);
        if n.saturating_mul(min_elem) > left {
            return Err(DecodeError::new(
                field,
                format!("length {n} exceeds the {left} bytes left in the message"),
            ));
        }
        Ok(n)
    }

    /// A `string` (UTF-8, NUL-terminated on the wire).
    pub fn string(&mut self, field: &str) -> Result<String> {
        let n = self.count(field, 1)?;
        if n == 0 {
            // Some writers emit a zero length for an empty string.
            return Ok(String::new());
        }
        let bytes = self.take(field, n)?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            return Err(DecodeError::new(field, "string is not NUL-terminated"));
        }
        String::from_utf8(text.to_vec())
            .map_err(|e| DecodeError::new(field, format!("not UTF-8: {e}")))
    }

    /// A `string[]`; elements are named `field[i]` in errors.
    pub fn string_seq(&mut self, field: &str) -> Result<Vec<String>> {
        // Each element is at least its 4-byte length.
        let n = self.count(field, 4)?;
        (0..n)
            .map(|i| self.string(&format!("{field}[{i}]")))
            .collect()
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self, field: &str) -> Result<Vec<f64>> {
        let n = self.count(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// A `uint8[]` (image and compressed-image data), borrowed from the message.
    pub fn bytes(&mut self, field: &str) -> Result<&'a [u8]> {
        let n = self.count(field, 1)?;
        self.take(field, n)
    }
}

/// Grows a little-endian CDR message field by field.
#[derive(Debug)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A message holding only the encapsulation header.
    pub fn new() -> Self {
        Self {
            buf: LITTLE_ENDIAN_HEADER.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        let body = self.buf.len() - LITTLE_ENDIAN_HEADER.len();
        let pad = body.div_ceil(n) * n - body;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    /// A `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }

    fn len(&mut self, n: usize) {
        // ROS messages never approach 4 G elements; saturate rather than wrap.
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }

    /// A `string[]`.
    pub fn string_seq(&mut self, values: &[String]) {
        self.len(values.len());
        for s in values {
            self.string(s);
        }
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self, values: &[f64]) {
        self.len(values.len());
        for &v in values {
            self.f64(v);
        }
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, values: &[u8]) {
        self.len(values.len());
        self.buf.extend(values);
    }

    /// The message bytes.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn big_endian_fields_read_back() {
        // 00 00 = big-endian; u8 at body 0, u32 aligned to 4, f64 aligned to 8.
        let mut b = vec![0, 0, 0, 0, 7, 0, 0, 0];
        b.extend(258u32.to_be_bytes());
        b.extend(0.25f64.to_be_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert!(!r.is_little_endian());
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.u32("b").unwrap(), 258);
        assert_eq!(r.f64("c").unwrap(), 0.25);
        assert_eq!(r.u8("d").unwrap_err().field, "d");
    }

    #[test]
    fn unknown_encapsulation_is_rejected() {
        // 00 07 is XCDR2 delimited: not what ROS 2 writes.
        let err = CdrReader::new(&[0, 7, 0, 0]).unwrap_err();
        assert_eq!(err.field, "encapsulation header");
        assert!(CdrReader::new(&[0, 1]).is_err());
    }

    #[test]
    fn writer_pads_relative_to_the_body() {
        let mut w = CdrWriter::new();
        w.u8(1);
        w.f64(2.0);
        let b = w.finish();
        assert_eq!(b.len(), 4 + 16);
        assert_eq!(&b[5..12], &[0; 7]);
    }
}
