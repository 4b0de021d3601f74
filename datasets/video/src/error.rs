//! Errors of the video reader and encoder. Every variant names the file.

use std::path::PathBuf;

/// Video decoding and encoding errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// FFmpeg refused an operation on a file (open, probe, read, decode, encode, mux).
    #[error("{action}: {source} ({})", path.display())]
    Ffmpeg {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// FFmpeg's error.
        #[source]
        source: ffmpeg_next::Error,
    },
    /// The file opened but is not what was expected (no video stream, truncated, wrong size).
    #[error("{message} ({})", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A query timestamp has no decoded frame within the tolerance.
    #[error("timestamp {timestamp:.6} s: {message} ({})", path.display())]
    Timestamp {
        /// The file.
        path: PathBuf,
        /// The query timestamp, seconds in the file's timeline.
        timestamp: f64,
        /// What was found instead.
        message: String,
    },
    /// A decoded or supplied image has the wrong shape.
    #[error(transparent)]
    Data(#[from] stellar_data::Error),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::Format`].
    pub(crate) fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A closure mapping an FFmpeg error to [`Error::Ffmpeg`] naming `path`.
    pub(crate) fn ffmpeg<'a>(
        action: &'static str,
        path: &'a std::path::Path,
    ) -> impl FnOnce(ffmpeg_next::Error) -> Self + 'a {
        move |source| Self::Ffmpeg {
            action,
            path: path.to_path_buf(),
            source,
        }
    }
}
