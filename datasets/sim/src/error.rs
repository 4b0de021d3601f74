//! Errors of the simulator client and the demonstration export.

use std::path::PathBuf;

/// Client and export errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The server process could not be started.
    #[error("cannot start the environment server `{python} {script}`: {source}", python = python.display(), script = script.display())]
    Spawn {
        /// Interpreter.
        python: PathBuf,
        /// Server script.
        script: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The backend's Python interpreter is missing (its environment was never created).
    #[error(
        "the Python of the {backend} environment server is missing: {}; create it with {}",
        python.display(),
        if backend == "libero" { "scripts/libero-env.sh (or set STELLAR_LIBERO_PYTHON)" } else { "scripts/bootstrap.sh (or set STELLAR_VENV)" }
    )]
    PythonMissing {
        /// Interpreter.
        python: PathBuf,
        /// Backend name.
        backend: String,
    },
    /// The server script is missing.
    #[error(
        "environment server script not found: {} (STELLAR_SIM_SERVER names it; unset, the \
         binary runs the server it ships)",
        .0.display()
    )]
    ScriptMissing(PathBuf),
    /// The server shipped inside the binary could not be written to the cache folder.
    #[error(
        "cannot write the environment server this binary ships to {}: {source} (set \
         STELLAR_CACHE to a writable folder, or STELLAR_SIM_SERVER to a server script)",
        dir.display()
    )]
    ShippedServer {
        /// The folder it goes to.
        dir: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Writing a request to the server failed (its stdin closed).
    #[error("sending `{op}` to the environment server failed: {source}; server stderr:\n{stderr}")]
    Send {
        /// Request op.
        op: String,
        /// The cause.
        #[source]
        source: std::io::Error,
        /// Last lines the server wrote to stderr.
        stderr: String,
    },
    /// The server exited (crashed or was killed) while a reply was awaited.
    #[error("the environment server exited ({status}) during `{op}`; server stderr:\n{stderr}")]
    Exited {
        /// Request op.
        op: String,
        /// Exit status, as text.
        status: String,
        /// Last lines the server wrote to stderr.
        stderr: String,
    },
    /// No reply within the timeout.
    #[error(
        "the environment server did not answer `{op}` within {seconds:.0} s; server stderr:\n{stderr}"
    )]
    Timeout {
        /// Request op.
        op: String,
        /// Timeout used.
        seconds: f64,
        /// Last lines the server wrote to stderr.
        stderr: String,
    },
    /// The server answered with an error reply (it keeps running).
    #[error("the environment server rejected `{op}` ({kind}): {message}")]
    Server {
        /// Request op.
        op: String,
        /// Error kind from the reply (`bad_request`, `unknown_task`, ...).
        kind: String,
        /// Message from the reply.
        message: String,
    },
    /// A reply broke the protocol (bad framing, missing fields, wrong sizes).
    #[error("protocol violation in `{op}`: {message}")]
    Protocol {
        /// Request op.
        op: String,
        /// What was wrong.
        message: String,
    },
    /// The client was used after `close`.
    #[error("the environment server is closed")]
    Closed,
    /// Writing the exported dataset failed.
    #[error(transparent)]
    LeRobot(#[from] stellar_lerobot::Error),
    /// A data-model value was rejected.
    #[error(transparent)]
    Data(#[from] stellar_data::Error),
    /// An export was asked for something impossible (no tasks, unknown task, ...).
    #[error("export: {0}")]
    Export(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl From<Error> for stellar_data::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::Data(d) => d,
            other => stellar_data::Error::Environment(Box::new(other)),
        }
    }
}
