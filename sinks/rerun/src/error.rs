//! The sink's error type: every variant names the file, URL or field it concerns.

/// What can go wrong while logging to Rerun (Rerun's own errors are boxed: they are large).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The recording could not be opened (file not creatable, URL not a Rerun proxy).
    #[error("rerun: opening {target}: {source}")]
    Open {
        /// The `.rrd` path or gRPC URL.
        target: String,
        /// Rerun's reason.
        #[source]
        source: Box<rerun::RecordingStreamError>,
    },
    /// A `--rerun` argument or path that is not a valid sink.
    #[error("rerun: {target}: {reason}")]
    Target {
        /// The argument as given.
        target: String,
        /// Why it was refused.
        reason: String,
    },
    /// Creating the folder of an `.rrd` file failed.
    #[error("rerun: creating the folder of {path}: {source}")]
    Folder {
        /// The `.rrd` path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Rerun refused to log an entity (its data could not be serialised).
    #[error("rerun: logging {entity} to {target}: {source}")]
    Log {
        /// Entity path.
        entity: String,
        /// The `.rrd` path or gRPC URL.
        target: String,
        /// Rerun's reason.
        #[source]
        source: Box<rerun::RecordingStreamError>,
    },
    /// Flushing did not reach the file or the receiver.
    #[error("rerun: flushing to {target}: {source}")]
    Flush {
        /// The `.rrd` path or gRPC URL.
        target: String,
        /// Rerun's reason.
        #[source]
        source: Box<rerun::sink::SinkFlushError>,
    },
    /// The `rerun` command-line tool failed or is missing ([`crate::cli`]).
    #[error("{what}: {reason}")]
    Cli {
        /// The command (or executable) concerned.
        what: String,
        /// What went wrong, with the tool's own output.
        reason: String,
    },
    /// Data handed to the sink that cannot be logged (wrong shape, non-finite values).
    #[error("rerun: {field}: {reason}")]
    Input {
        /// The argument or field at fault.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl Error {
    /// An [`Error::Input`] for `field`.
    pub fn input(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Input {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;
