//! Errors of the memoVB statistics operator.

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A statistic cannot be represented in fixed point (non-finite or too large).
    #[error("statistic {what} = {value} cannot be represented in fixed point (|v| must be < 2^62)")]
    Unrepresentable {
        /// Which statistic.
        what: String,
        /// Its value.
        value: f64,
    },
    /// The timely computation failed.
    #[error("timely: {0}")]
    Timely(String),
    /// A knowledge-space error.
    #[error(transparent)]
    Knowledge(#[from] stellar_knowledge::Error),
}

/// Result alias.
pub type Result<T> = std::result::Result<T, Error>;
