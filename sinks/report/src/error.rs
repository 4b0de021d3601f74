//! Errors of the report sink.

use std::path::PathBuf;

/// Everything that can go wrong reading or summarising a success matrix.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be read or written.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done ("reading", "writing").
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A cell, row or the shape of a success matrix is wrong.
    #[error("{origin}: {message}")]
    Matrix {
        /// Where the matrix came from (a file path, or "matrix" for in-memory data).
        origin: String,
        /// What is wrong, naming the row and column.
        message: String,
    },
    /// A line of a loss log is wrong.
    #[error("{origin}: {message}")]
    Losses {
        /// The file.
        origin: String,
        /// What is wrong, naming the line and the column.
        message: String,
    },
    /// Seeds disagree on the number of tasks.
    #[error("success matrices disagree on the number of tasks: {0}")]
    SeedMismatch(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;
