//! The closing record of an open task stream: `meta/stellar_stream.json` in the dataset.
//!
//! `{"closed": [instructions...], "ended": false}`. `stellar run --follow` treats a listed task
//! as complete and ends once `ended` is set and every task is learned. `stellar close` writes it
//! from the command line (replacing the file atomically); the ingestion service writes it as a
//! staged metadata file of the dataset writer's commit, so a close and the episodes before it
//! become visible together and a concurrent commit cannot drop it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, io};

/// File name of the record inside `meta/`.
pub const STREAM_RECORD_FILE: &str = "stellar_stream.json";

/// The closing record of an open stream.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamRecord {
    /// Instructions of the tasks that are complete.
    #[serde(default)]
    pub closed: Vec<String>,
    /// No task will be added after the ones in the dataset.
    #[serde(default)]
    pub ended: bool,
}

/// The closing record's path in a dataset.
pub fn stream_record_path(dataset: &Path) -> PathBuf {
    dataset.join("meta").join(STREAM_RECORD_FILE)
}

impl StreamRecord {
    /// Reads the record of `dataset` (an empty record when there is none); errors name the
    /// file.
    pub fn load(dataset: &Path) -> Result<Self> {
        let path = stream_record_path(dataset);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| Error::Json {
                path,
                message: format!("not a stream record: {e}"),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(io("reading the stream record", &path)(e)),
        }
    }

    /// Adds `instruction` to the closed tasks (once); true when it was not there.
    pub fn close(&mut self, instruction: &str) -> bool {
        if self.closed.iter().any(|c| c == instruction) {
            return false;
        }
        self.closed.push(instruction.to_string());
        true
    }

    /// The record as the bytes written to disk.
    pub fn to_bytes(&self) -> Vec<u8> {
        // A struct of strings and a bool always serialises.
        serde_json::to_vec_pretty(self).unwrap_or_default()
    }

    /// Writes the record atomically (a synced temporary file renamed over the old one). For a
    /// dataset no writer holds open; the service stages the record in its commits instead.
    pub fn save(&self, dataset: &Path) -> Result<()> {
        let path = stream_record_path(dataset);
        let tmp = path.with_extension("json.partial");
        crate::spool::write_synced(&tmp, &self.to_bytes())?;
        std::fs::rename(&tmp, &path).map_err(io("renaming the stream record into place", &path))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn round_trips_and_closes_once() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("meta")).unwrap();
        assert_eq!(
            StreamRecord::load(dir.path()).unwrap(),
            StreamRecord::default()
        );
        let mut r = StreamRecord::default();
        assert!(r.close("Open the drawer."));
        assert!(!r.close("Open the drawer."));
        r.ended = true;
        r.save(dir.path()).unwrap();
        assert_eq!(StreamRecord::load(dir.path()).unwrap(), r);
        std::fs::write(stream_record_path(dir.path()), "{").unwrap();
        let e = StreamRecord::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("stellar_stream.json"), "{e}");
    }
}
