//! Errors of the data model.

/// Errors raised while building or validating data-model values.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A buffer or vector does not have the length its declared shape implies.
    #[error("{what}: expected {expected} values, got {actual}")]
    Shape {
        /// Which value is malformed (e.g. "image corner2", "frame 3 action").
        what: String,
        /// Number of values the shape implies.
        expected: usize,
        /// Number of values present.
        actual: usize,
    },
    /// A value is NaN or infinite where finite numbers are required.
    #[error("{what}: non-finite value {value} at position {position}")]
    NonFinite {
        /// Which value is malformed.
        what: String,
        /// Index of the first offending element.
        position: usize,
        /// The offending value.
        value: f32,
    },
    /// An episode is internally inconsistent (frame order, missing cameras, ...).
    #[error("episode {episode}: {message}")]
    Episode {
        /// Episode index.
        episode: usize,
        /// What is wrong.
        message: String,
    },
    /// An environment backend failed (server crashed, timed out, rejected a request, ...).
    #[error("environment: {0}")]
    Environment(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
    /// A dataset source failed while producing the next episode.
    #[error("episode source: {0}")]
    Source(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
}

/// Result alias of the data model.
pub type Result<T> = std::result::Result<T, Error>;

/// Fails with [`Error::NonFinite`] at the first NaN or infinite element of `values`.
pub(crate) fn check_finite(what: impl FnOnce() -> String, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(position) => Err(Error::NonFinite {
            what: what(),
            position,
            value: values[position],
        }),
    }
}
