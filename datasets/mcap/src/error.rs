//! Errors of the MCAP reader. Every variant names the file; data errors also name the topic
//! and the field.

use std::path::PathBuf;

/// Reader errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The recording.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a readable MCAP file (truncated, bad magic, corrupt record or chunk).
    #[error("{}: not a readable MCAP file (truncated or corrupt): {source}", path.display())]
    Mcap {
        /// The recording.
        path: PathBuf,
        /// The cause.
        #[source]
        source: mcap::McapError,
    },
    /// A topic the layout needs has no messages in the file.
    #[error("{}: topic `{topic}` has no messages (topics present: {present:?})", path.display())]
    MissingTopic {
        /// The recording.
        path: PathBuf,
        /// The missing topic.
        topic: String,
        /// The topics the file does hold.
        present: Vec<String>,
    },
    /// A topic's schema or message encoding is not the one the layout expects.
    #[error(
        "{}: topic `{topic}` has schema `{schema}` encoded as `{encoding}`, expected `{expected}` as `cdr`",
        path.display()
    )]
    Schema {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The schema name found (empty when the channel has none).
        schema: String,
        /// The message encoding found.
        encoding: String,
        /// The schema name expected.
        expected: &'static str,
    },
    /// A message or metadata field is malformed (short buffer, NaN, ragged arrays, ...).
    #[error("{}: topic `{topic}` field `{field}`: {message}", path.display())]
    Field {
        /// The recording.
        path: PathBuf,
        /// The topic, or `metadata:<name>` for a metadata record.
        topic: String,
        /// The field (e.g. `position[3] (idx24_arm_l_joint4)`).
        field: String,
        /// What is wrong, with the message's log time where known.
        message: String,
    },
    /// The recording as a whole cannot become an episode (topics do not overlap in time, ...).
    #[error("{}: {message}", path.display())]
    Recording {
        /// The recording.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The recording exceeds one of the reader's [`RecordingLimits`](crate::RecordingLimits)
    /// (named by its field), or its timing cannot be resampled (a gap, a clock going
    /// backwards). Nothing sized from the recording was allocated past the limit.
    #[error("{}: over the limit `{limit}`: {message}", path.display())]
    Limit {
        /// The recording.
        path: PathBuf,
        /// The limit's field in [`RecordingLimits`](crate::RecordingLimits)
        /// (`max_gap_ns`, ...), or `monotonic_clock` for log times going backwards.
        limit: &'static str,
        /// What exceeds it, with the topic and the log time where they apply.
        message: String,
    },
    /// The reader's layout is invalid.
    #[error("recording layout: field `{field}`: {message}")]
    Layout {
        /// The layout field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// Result alias of the MCAP reader.
pub type Result<T> = std::result::Result<T, Error>;
