//! The crate's error type.

/// Everything that can go wrong while configuring, building, running or (de)serialising a policy.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration field holds a value the networks cannot be built with.
    #[error("invalid policy configuration: field `{field}` = {value}: {reason}")]
    Config {
        /// Dotted path of the offending field, e.g. `transformer.num_heads`.
        field: String,
        /// The offending value, rendered.
        value: String,
        /// Why the value is rejected.
        reason: String,
    },
    /// A batch or observation tensor does not have the shape the configuration implies.
    #[error("bad input `{name}`: expected {expected}, got {got}")]
    Shape {
        /// Which input (e.g. `images[wrist]`).
        name: String,
        /// What the configuration implies.
        expected: String,
        /// What was passed.
        got: String,
    },
    /// A knowledge prior's tensors are inconsistent with each other or with the latent size.
    #[error("bad knowledge prior: {0}")]
    Prior(String),
    /// A file could not be read or written.
    #[error("{context}: {source}: {path}")]
    Io {
        /// What was being done.
        context: String,
        /// The file involved.
        path: std::path::PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint or model file is malformed.
    #[error("bad file ({reason}): {path}")]
    File {
        /// The file involved.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The tokenizer failed.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    /// libtorch reported an error.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// JSON (de)serialisation of a configuration failed.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for a configuration error.
    pub fn config(field: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        Error::Config {
            field: field.to_owned(),
            value: value.to_string(),
            reason: reason.to_owned(),
        }
    }

    /// Shorthand for a shape error.
    pub fn shape(name: &str, expected: impl std::fmt::Display, got: impl std::fmt::Debug) -> Self {
        Error::Shape {
            name: name.to_owned(),
            expected: expected.to_string(),
            got: format!("{got:?}"),
        }
    }
}
