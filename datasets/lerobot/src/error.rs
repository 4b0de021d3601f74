//! Errors of the LeRobot reader and writer. Every variant names the file; data errors also
//! name the field (column) and, where known, the row.

use std::path::PathBuf;

/// Reader/writer errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be opened, read or written.
    #[error("{action}: {source} ({})", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A JSON or JSON-lines file is malformed.
    #[error("invalid JSON: {source} ({})", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A parquet file is corrupt or unreadable.
    #[error("parquet: {source} ({})", path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// An arrow operation on a file's data failed.
    #[error("arrow: {source} ({})", path.display())]
    Arrow {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A field (column, JSON key) is missing, has the wrong type or shape, or holds bad values.
    #[error("field `{field}`: {message} ({})", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// Column or JSON key.
        field: String,
        /// What is wrong (includes the row where known).
        message: String,
    },
    /// The dataset as a whole is inconsistent or of an unsupported kind.
    #[error("{message} ({})", path.display())]
    Format {
        /// The file or dataset root.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A camera's video file is missing, corrupt or truncated, or lacks a frame the episode
    /// needs (the inner error names the file and, for a timestamp, the time).
    #[error("video feature `{feature}`: {source}")]
    Video {
        /// Video feature key.
        feature: String,
        /// The cause.
        #[source]
        source: stellar_video::Error,
    },
    /// A data-model value was rejected (writer input validation).
    #[error(transparent)]
    Data(#[from] stellar_data::Error),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::Field`].
    pub(crate) fn field(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self::Field {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`Error::Format`].
    pub(crate) fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Format {
            path: path.into(),
            message: message.into(),
        }
    }
}
