//! Errors of the HDF5 readers. Every variant names the file; those about its contents also
//! name the HDF5 path (`data/demo_3/obs/joint_states`, `state/joint/position`, ...).

use std::path::PathBuf;

/// Reader errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file or folder could not be read (missing, unreadable, not a directory, ...).
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// libhdf5 could not open the file (not HDF5, truncated, corrupt).
    #[error("{}: not a readable HDF5 file: {message}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// libhdf5's message.
        message: String,
    },
    /// A group, dataset or attribute the layout needs is not in the file.
    #[error("{}: HDF5 path `{object}` is missing{}", path.display(), present_list(present))]
    Missing {
        /// The file.
        path: PathBuf,
        /// The missing group, dataset, or `group@attribute`.
        object: String,
        /// What the parent group holds instead (empty when unknown).
        present: Vec<String>,
    },
    /// A dataset does not have the shape the layout needs.
    #[error("{}: HDF5 path `{object}` has shape {actual:?}, expected {expected}", path.display())]
    Shape {
        /// The file.
        path: PathBuf,
        /// The dataset.
        object: String,
        /// What the layout needs, in words (`(T, 7) with T = 52`, ...).
        expected: String,
        /// The dataset's shape.
        actual: Vec<usize>,
    },
    /// A dataset or attribute has a value the layout cannot use (wrong dtype, NaN, bad JSON,
    /// an index out of range, a read that libhdf5 refused, ...).
    #[error("{}: HDF5 path `{object}`: {message}", path.display())]
    Value {
        /// The file.
        path: PathBuf,
        /// The dataset, group, or `group@attribute`.
        object: String,
        /// What is wrong.
        message: String,
    },
    /// A side file of the dataset (AgiBot World's `task_info/task_<id>.json`) is malformed.
    #[error("{}: {message}", path.display())]
    Sidecar {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// A camera video could not be read (the message names the file).
    #[error(transparent)]
    Video(#[from] stellar_video::Error),
    /// The path given is none of the layouts this crate reads.
    #[error("{}: {message}", path.display())]
    Layout {
        /// The file or folder.
        path: PathBuf,
        /// What was looked for.
        message: String,
    },
}

fn present_list(present: &[String]) -> String {
    if present.is_empty() {
        String::new()
    } else {
        format!(" (its group holds: {})", present.join(", "))
    }
}

/// Result alias of the HDF5 readers.
pub type Result<T> = std::result::Result<T, Error>;
