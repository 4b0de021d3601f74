//! The spool: uploads made durable before they are acknowledged.
//!
//! An accepted upload is written to `tmp/<id>-<n>.mcap`, synced, and renamed to `<id>.mcap`
//! beside its description `<id>.json` (robot, size, arrival time; renamed into place first);
//! then the spool folder itself is synced, so the rename survives a crash. Only then is the
//! upload acknowledged. The dataset writer appends spooled uploads and removes them once its
//! commit (which records their ids in the ingest ledger) is on disk; whatever is still spooled
//! at start-up and not in the ledger is appended then (recovery). `<id>` is the upload's content
//! hash, so a second identical upload renames onto the same name: the spool can hold an upload
//! once only.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result, io};

/// The SHA-256 of an upload's bytes, lowercase hex: the episode's identity.
pub fn content_id(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// Whether `s` has the shape of a content id (64 lowercase hex digits).
pub fn is_content_id(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// Writes `bytes` to `path` and syncs the file.
pub(crate) fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(io("creating file", path))?;
    f.write_all(bytes).map_err(io("writing file", path))?;
    f.sync_all().map_err(io("syncing file", path))
}

/// Syncs a folder (its entries, after renames).
pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io("syncing folder", dir))
}

/// What the spool keeps beside an upload.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SpoolEntry {
    /// Content id (SHA-256, hex).
    pub id: String,
    /// The robot that uploaded it.
    pub robot: String,
    /// The upload's size in bytes.
    pub bytes: u64,
    /// Arrival time, milliseconds since the Unix epoch.
    pub received_ms: u64,
    /// The task's instruction, as read from the recording.
    pub task: String,
}

/// The spool folder.
#[derive(Debug)]
pub struct Spool {
    dir: PathBuf,
    tmp: PathBuf,
    next: AtomicU64,
}

impl Spool {
    /// Opens (creating) the spool at `dir`, removing temporary files an interrupted upload left.
    pub fn open(dir: &Path) -> Result<Self> {
        let tmp = dir.join("tmp");
        std::fs::create_dir_all(&tmp).map_err(io("creating the spool folder", &tmp))?;
        for entry in std::fs::read_dir(&tmp).map_err(io("listing the spool folder", &tmp))? {
            let path = entry.map_err(io("listing the spool folder", &tmp))?.path();
            std::fs::remove_file(&path).map_err(io("removing an unfinished upload", &path))?;
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            tmp,
            next: AtomicU64::new(0),
        })
    }

    /// The spool folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of a spooled upload.
    pub fn recording_path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.mcap"))
    }

    fn entry_path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.json"))
    }

    /// Writes `bytes` under a fresh temporary name (not yet synced): what the validation reads.
    pub fn stage(&self, id: &str, bytes: &[u8]) -> Result<PathBuf> {
        let n = self.next.fetch_add(1, Ordering::Relaxed);
        let path = self.tmp.join(format!("{id}-{n}.mcap"));
        let mut f = File::create(&path).map_err(io("creating file", &path))?;
        f.write_all(bytes).map_err(io("writing file", &path))?;
        Ok(path)
    }

    /// Makes a staged upload durable: syncs it, renames its description and then it into
    /// place, syncs the folder. When this returns the upload survives a crash.
    pub fn commit(&self, staged: &Path, entry: &SpoolEntry) -> Result<()> {
        File::open(staged)
            .and_then(|f| f.sync_all())
            .map_err(io("syncing an upload", staged))?;
        let desc_tmp = staged.with_extension("json");
        let desc = serde_json::to_vec_pretty(entry).unwrap_or_default();
        write_synced(&desc_tmp, &desc)?;
        let desc_path = self.entry_path(&entry.id);
        std::fs::rename(&desc_tmp, &desc_path)
            .map_err(io("renaming into the spool", &desc_path))?;
        let path = self.recording_path(&entry.id);
        std::fs::rename(staged, &path).map_err(io("renaming into the spool", &path))?;
        sync_dir(&self.dir)
    }

    /// Removes a staged upload that was refused.
    pub fn discard(&self, staged: &Path) {
        // Nothing refers to it; a leftover is removed at the next start.
        let _ = std::fs::remove_file(staged);
    }

    /// Removes a spooled upload once the dataset holds it.
    pub fn remove(&self, id: &str) -> Result<()> {
        for path in [self.recording_path(id), self.entry_path(id)] {
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(io("removing a spooled upload", &path)(e)),
            }
        }
        Ok(())
    }

    /// Every spooled upload, oldest first. An upload whose description is missing (a crash
    /// between the two renames cannot cause that, a manual edit can) is listed as robot
    /// `unknown`, task empty (read from the recording again).
    pub fn list(&self) -> Result<Vec<SpoolEntry>> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&self.dir).map_err(io("listing the spool", &self.dir))? {
            let path = entry.map_err(io("listing the spool", &self.dir))?.path();
            let Some(id) = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix(".mcap"))
                .filter(|n| is_content_id(n))
            else {
                continue;
            };
            let desc = self.entry_path(id);
            let entry = match std::fs::read(&desc) {
                Ok(bytes) => {
                    serde_json::from_slice::<SpoolEntry>(&bytes).map_err(|e| Error::Json {
                        path: desc.clone(),
                        message: format!("not a spool entry: {e}"),
                    })?
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => SpoolEntry {
                    id: id.to_string(),
                    robot: "unknown".into(),
                    bytes: std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0),
                    received_ms: 0,
                    task: String::new(),
                },
                Err(e) => return Err(io("reading a spool entry", &desc)(e)),
            };
            out.push(entry);
        }
        out.sort_by(|a, b| (a.received_ms, &a.id).cmp(&(b.received_ms, &b.id)));
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn content_id_is_sha256() {
        // FIPS 180-2 test vector.
        assert_eq!(
            content_id(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert!(is_content_id(&content_id(b"")));
        assert!(!is_content_id("xyz"));
    }

    #[test]
    fn commit_list_remove() {
        let dir = tempfile::tempdir().unwrap();
        let spool = Spool::open(dir.path()).unwrap();
        let id = content_id(b"one");
        let staged = spool.stage(&id, b"one").unwrap();
        // A second stage of the same content does not collide.
        let staged2 = spool.stage(&id, b"one").unwrap();
        assert_ne!(staged, staged2);
        let entry = SpoolEntry {
            id: id.clone(),
            robot: "r1".into(),
            bytes: 3,
            received_ms: 7,
            task: "t".into(),
        };
        spool.commit(&staged, &entry).unwrap();
        assert_eq!(std::fs::read(spool.recording_path(&id)).unwrap(), b"one");
        assert_eq!(spool.list().unwrap(), vec![entry]);
        // Reopening clears the abandoned temporary file, keeps the spooled one.
        let spool = Spool::open(dir.path()).unwrap();
        assert!(!staged2.exists());
        assert_eq!(spool.list().unwrap().len(), 1);
        spool.remove(&id).unwrap();
        assert!(spool.list().unwrap().is_empty());
    }
}
