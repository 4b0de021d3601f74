//! Errors of the ingestion service's setup and storage (what the HTTP layer reports to a client
//! is a [`crate::Rejection`]). Every variant names the file or the flag.

use std::path::PathBuf;

/// Setup and storage errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read, written or synced.
    #[error("{action}: {source} ({})", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The tokens file is malformed.
    #[error("{}: {message}", path.display())]
    Tokens {
        /// The tokens file.
        path: PathBuf,
        /// What is wrong (names the robot and the key).
        message: String,
    },
    /// A JSON file of the service (ledger, closing record, spool entry) is malformed.
    #[error("{}: {message}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The TLS certificate or key cannot be used.
    #[error("{}: {message}", path.display())]
    Tls {
        /// The certificate or key file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The service's configuration cannot run (names the flag).
    #[error("{flag}: {message}")]
    Config {
        /// The flag or setting.
        flag: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The dataset cannot be read or appended to.
    #[error(transparent)]
    Dataset(#[from] stellar_lerobot::Error),
    /// A spooled recording could not be read back during recovery.
    #[error(transparent)]
    Recording(#[from] stellar_mcap::Error),
    /// The dataset writer has stopped (after an earlier error, or at shutdown).
    #[error("the dataset writer has stopped: {0}")]
    WriterStopped(String),
}

/// Result alias of the ingestion service.
pub type Result<T> = std::result::Result<T, Error>;

/// Maps an I/O error to [`Error::Io`] naming `path`.
pub(crate) fn io(
    action: &'static str,
    path: &std::path::Path,
) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.to_path_buf();
    move |source| Error::Io {
        action,
        path,
        source,
    }
}
