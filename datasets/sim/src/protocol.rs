//! Protocol framing (see `PROTOCOL.md`): a u32 little-endian header length, a JSON header,
//! then the binary blobs whose byte lengths the header lists under `"blobs"`.

use std::io::{Read, Write};

use serde_json::Value;

/// Protocol version this client speaks.
pub const PROTOCOL_VERSION: u64 = 1;

/// Largest header accepted (guards against reading garbage as a length).
const MAX_HEADER: usize = 64 << 20;

/// One protocol message.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    /// JSON header (`id`, `op` or `ok`, arguments or results).
    pub header: Value,
    /// Binary payloads referenced from the header by index.
    pub blobs: Vec<Vec<u8>>,
}

/// Writes one message; sets the header's `blobs` field to the blob lengths.
pub fn write_message(w: &mut impl Write, header: &Value, blobs: &[&[u8]]) -> std::io::Result<()> {
    let mut header = header.clone();
    if let Value::Object(m) = &mut header {
        m.insert(
            "blobs".into(),
            Value::Array(blobs.iter().map(|b| Value::from(b.len())).collect()),
        );
    }
    let body = serde_json::to_vec(&header).map_err(std::io::Error::other)?;
    w.write_all(&(body.len() as u32).to_le_bytes())?;
    w.write_all(&body)?;
    for b in blobs {
        w.write_all(b)?;
    }
    w.flush()
}

/// Reads one message; `Ok(None)` at a clean end of stream.
pub fn read_message(r: &mut impl Read) -> std::io::Result<Option<Message>> {
    let mut len = [0u8; 4];
    match r.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let n = u32::from_le_bytes(len) as usize;
    if n > MAX_HEADER {
        return Err(std::io::Error::other(format!(
            "header length {n} exceeds {MAX_HEADER}"
        )));
    }
    let mut body = vec![0u8; n];
    r.read_exact(&mut body)?;
    let header: Value = serde_json::from_slice(&body).map_err(std::io::Error::other)?;
    let mut blobs = Vec::new();
    if let Some(sizes) = header.get("blobs").and_then(|b| b.as_array()) {
        for s in sizes {
            let s = s
                .as_u64()
                .ok_or_else(|| std::io::Error::other("blob size is not an integer"))?;
            let mut b = vec![0u8; s as usize];
            r.read_exact(&mut b)?;
            blobs.push(b);
        }
    }
    Ok(Some(Message { header, blobs }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() -> std::io::Result<()> {
        let mut buf = Vec::new();
        let h = serde_json::json!({"id": 3, "op": "step", "actions": [[0.5, -1.0]]});
        write_message(&mut buf, &h, &[b"abc", b""])?;
        write_message(&mut buf, &serde_json::json!({"id": 4}), &[])?;
        let mut r = buf.as_slice();
        let m = read_message(&mut r)?.ok_or_else(|| std::io::Error::other("eof"))?;
        assert_eq!(m.header["actions"][0][1], -1.0);
        assert_eq!(m.blobs, vec![b"abc".to_vec(), Vec::new()]);
        let m2 = read_message(&mut r)?.ok_or_else(|| std::io::Error::other("eof"))?;
        assert_eq!(m2.header["id"], 4);
        assert!(read_message(&mut r)?.is_none());
        Ok(())
    }

    #[test]
    fn truncated_frame_is_an_error() {
        let mut buf = Vec::new();
        let _ = write_message(&mut buf, &serde_json::json!({"id": 1}), &[b"xyz"]);
        buf.truncate(buf.len() - 1);
        assert!(read_message(&mut buf.as_slice()).is_err());
    }
}
