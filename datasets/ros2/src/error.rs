//! Decode errors: which field of the message was being read and what was wrong.

/// A message that cannot be decoded. Callers add the file and topic.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct DecodeError {
    /// Field path, e.g. `header.frame_id`, `position` or `data`.
    pub field: String,
    /// What was wrong.
    pub message: String,
}

impl DecodeError {
    /// An error at `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Result alias of the codec.
pub type Result<T> = std::result::Result<T, DecodeError>;
