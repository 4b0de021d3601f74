//! The ingest ledger: `meta/stellar_ingest.jsonl`, which uploads the dataset holds.
//!
//! One JSON line per appended upload, in episode order, **appended** (never rewritten): before
//! each dataset commit the writer appends the lines of the episodes it commits and syncs the
//! file; the commit then publishes them. A line counts only when its episode is committed
//! (`episode_index` below `meta/info.json`'s `total_episodes`), so lines a kill left between
//! the append and the commit point are ignored by [`Ledger::load`] and cut off by the writer
//! when it opens the dataset again ([`truncate_uncommitted`]). That is what makes a restart
//! exact: a spooled upload in the ledger was appended (its spool file is removed), one not in
//! it was not (it is appended now).
//!
//! Datasets written before the ledger was a log keep their `meta/stellar_ingest.json` (one
//! JSON document, [`LEGACY_LEDGER_FILE`]): it is read first, and new lines go to the log.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, io};

/// File name of the ledger inside `meta/`.
pub const LEDGER_FILE: &str = "stellar_ingest.jsonl";
/// The ledger as one JSON document, as datasets written before the log have it (read only).
pub const LEGACY_LEDGER_FILE: &str = "stellar_ingest.json";

/// One appended upload.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LedgerEntry {
    /// Content id (SHA-256 of the upload, hex).
    pub id: String,
    /// Episode index in the dataset.
    pub episode_index: usize,
    /// The robot that uploaded it.
    pub robot: String,
    /// The task's instruction.
    pub task: String,
    /// Size of the upload in bytes.
    pub bytes: u64,
    /// Arrival time, milliseconds since the Unix epoch.
    pub received_ms: u64,
}

/// Every upload the dataset holds, in episode order.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ledger {
    /// The appended uploads.
    pub episodes: Vec<LedgerEntry>,
}

/// The log's path in `dataset`.
pub(crate) fn ledger_path(dataset: &Path) -> PathBuf {
    dataset.join("meta").join(LEDGER_FILE)
}

/// Episodes the committed dataset holds (`meta/info.json`'s `total_episodes`; 0 without one).
fn committed_episodes(dataset: &Path) -> Result<usize> {
    let path = dataset.join("meta").join("info.json");
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(io("reading dataset info", &path)(e)),
    };
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| Error::Json {
        path: path.clone(),
        message: e.to_string(),
    })?;
    v["total_episodes"]
        .as_u64()
        .map(|n| n as usize)
        .ok_or_else(|| Error::Json {
            path,
            message: "no `total_episodes`".into(),
        })
}

/// The log's entries and, beside each, the byte offset just after its line. A last line
/// without its newline (cut by a kill mid-append) is left out; any other bad line is an error.
fn read_log(path: &Path) -> Result<Vec<(LedgerEntry, u64)>> {
    let text = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io("reading the ingest ledger", path)(e)),
    };
    let mut out = Vec::new();
    let mut start = 0usize;
    for (n, line) in text.split_inclusive(|&b| b == b'\n').enumerate() {
        let end = start + line.len();
        if !line.ends_with(b"\n") {
            break;
        }
        let entry: LedgerEntry =
            serde_json::from_slice(&line[..line.len() - 1]).map_err(|e| Error::Json {
                path: path.to_path_buf(),
                message: format!("line {}: not a ledger entry: {e}", n + 1),
            })?;
        out.push((entry, end as u64));
        start = end;
    }
    Ok(out)
}

impl Ledger {
    /// Reads the ledger of `dataset`: the legacy document, then the log, keeping the entries
    /// of committed episodes (empty when the dataset has none).
    pub fn load(dataset: &Path) -> Result<Self> {
        // The log first: a commit between the two reads only adds committed episodes, and
        // lines past the count read second are of episodes not yet committed.
        let log = read_log(&ledger_path(dataset))?;
        let committed = committed_episodes(dataset)?;
        let legacy_path = dataset.join("meta").join(LEGACY_LEDGER_FILE);
        let mut episodes = match std::fs::read(&legacy_path) {
            Ok(bytes) => {
                serde_json::from_slice::<Ledger>(&bytes)
                    .map_err(|e| Error::Json {
                        path: legacy_path.clone(),
                        message: format!("not an ingest ledger: {e}"),
                    })?
                    .episodes
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(io("reading the ingest ledger", &legacy_path)(e)),
        };
        episodes.extend(log.into_iter().map(|(e, _)| e));
        episodes.retain(|e| e.episode_index < committed);
        Ok(Self { episodes })
    }

    /// The entries as log lines.
    pub fn to_lines(entries: &[LedgerEntry]) -> Vec<u8> {
        let mut out = Vec::new();
        for e in entries {
            // A struct of strings and integers always serialises.
            if let Ok(line) = serde_json::to_vec(e) {
                out.extend(line);
                out.push(b'\n');
            }
        }
        out
    }
}

/// Cuts the log of `dataset` back to the entries of its `committed` episodes: what a kill
/// between an append and its commit left goes, so that the next lines follow the committed
/// ones. Called by the writer, which holds the dataset's lock.
pub(crate) fn truncate_uncommitted(dataset: &Path, committed: usize) -> Result<()> {
    let path = ledger_path(dataset);
    let Ok(meta) = std::fs::metadata(&path) else {
        return Ok(());
    };
    let keep = read_log(&path)?
        .into_iter()
        .take_while(|(e, _)| e.episode_index < committed)
        .last()
        .map_or(0, |(_, end)| end);
    if keep < meta.len() {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io("opening the ingest ledger", &path))?;
        f.set_len(keep)
            .and_then(|()| f.sync_all())
            .map_err(io("cutting the ingest ledger back", &path))?;
        tracing::info!(
            bytes = meta.len() - keep,
            "ingest ledger: removed the lines of an append that was never committed"
        );
    }
    Ok(())
}

/// Appends `entries` to the log of `dataset` (whose `meta/` exists) and syncs it.
pub(crate) fn append(dataset: &Path, entries: &[LedgerEntry]) -> Result<()> {
    let path = ledger_path(dataset);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(io("opening the ingest ledger", &path))?;
    f.write_all(&Ledger::to_lines(entries))
        .and_then(|()| f.sync_data())
        .map_err(io("appending to the ingest ledger", &path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(i: usize) -> LedgerEntry {
        LedgerEntry {
            id: format!("{i:064x}"),
            episode_index: i,
            robot: "r1".into(),
            task: "t".into(),
            bytes: 10,
            received_ms: 1,
        }
    }

    #[test]
    fn only_committed_lines_count_and_the_rest_is_cut_back() -> Result<()> {
        let dir = tempfile::tempdir().map_err(io("tempdir", Path::new("/tmp")))?;
        let ds = dir.path();
        let meta = ds.join("meta");
        std::fs::create_dir_all(&meta).map_err(io("mkdir", &meta))?;
        std::fs::write(meta.join("info.json"), r#"{"total_episodes": 2}"#)
            .map_err(io("write", &meta))?;
        append(ds, &[entry(0), entry(1)])?;
        // An append not committed, and a line cut in the middle.
        append(ds, &[entry(2)])?;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(ledger_path(ds))
            .map_err(io("open", &meta))?;
        f.write_all(b"{\"id\": \"ab").map_err(io("write", &meta))?;
        assert_eq!(Ledger::load(ds)?.episodes, vec![entry(0), entry(1)]);
        truncate_uncommitted(ds, 2)?;
        let text = std::fs::read(ledger_path(ds)).map_err(io("read", &meta))?;
        assert_eq!(text, Ledger::to_lines(&[entry(0), entry(1)]));
        // A legacy document is read first.
        let legacy = Ledger {
            episodes: vec![entry(0)],
        };
        std::fs::write(
            meta.join(LEGACY_LEDGER_FILE),
            serde_json::to_vec(&legacy).unwrap_or_default(),
        )
        .map_err(io("write", &meta))?;
        std::fs::write(ledger_path(ds), Ledger::to_lines(&[entry(1)]))
            .map_err(io("write", &meta))?;
        assert_eq!(Ledger::load(ds)?.episodes, vec![entry(0), entry(1)]);
        // A garbled line in the middle is an error naming it.
        std::fs::write(ledger_path(ds), b"{}\n{}\n").map_err(io("write", &meta))?;
        let err = Ledger::load(ds)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("line 1"), "{err}");
        Ok(())
    }
}
