//! The ingest ledger: `meta/stellar_ingest.json`, which uploads the dataset holds.
//!
//! The writer stages the whole ledger into every commit, so it changes atomically with the
//! episodes it lists: an upload is in the ledger exactly when its episode is in the dataset.
//! That is what makes a restart exact: a spooled upload in the ledger was appended (its spool
//! file is removed), one not in it was not (it is appended now).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, io};

/// File name of the ledger inside `meta/`.
pub const LEDGER_FILE: &str = "stellar_ingest.json";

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

impl Ledger {
    /// Reads the ledger of `dataset` (empty when the dataset has none).
    pub fn load(dataset: &Path) -> Result<Self> {
        let path = dataset.join("meta").join(LEDGER_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| Error::Json {
                path,
                message: format!("not an ingest ledger: {e}"),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(io("reading the ingest ledger", &path)(e)),
        }
    }

    /// The ledger as the bytes staged into a commit.
    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }
}
