//! Errors of the knowledge space.

use std::path::PathBuf;

/// Everything that can go wrong while fitting or querying the knowledge space.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration field holds a value it may not take.
    #[error("invalid config field `{field}`: {reason}")]
    Config {
        /// The offending field, as spelled in the config file.
        field: &'static str,
        /// Why the value is rejected, with the value.
        reason: String,
    },
    /// Input latents are unusable (NaN, wrong dimension, empty batch...).
    #[error("invalid input: {0}")]
    Input(String),
    /// A numerical step failed (a non positive-definite scale matrix, a non-finite ELBO...).
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// A snapshot or report could not be (de)serialised.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    /// A file could not be read or parsed.
    #[error("{reason}: {path}")]
    File {
        /// What went wrong.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// I/O error while reading or writing a file.
    #[error("i/o error: {source}: {path}")]
    Io {
        /// The underlying error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn input(msg: impl Into<String>) -> Self {
        Error::Input(msg.into())
    }
    pub(crate) fn config(field: &'static str, reason: impl Into<String>) -> Self {
        Error::Config {
            field,
            reason: reason.into(),
        }
    }
}
