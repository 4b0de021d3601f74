//! Errors of the robot sink: configuration errors name the file and field, command errors
//! name the step and joint.

use std::path::PathBuf;

/// Robot sink errors.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}: {action}: {source}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// An embodiment file is not valid TOML or has unknown / mistyped keys.
    #[error("{}: {source}", path.display())]
    Toml {
        /// The file.
        path: PathBuf,
        /// The cause (names the key and line).
        #[source]
        source: Box<toml::de::Error>,
    },
    /// An embodiment value is out of range or inconsistent.
    #[error("{origin}: field `{field}`: {message}")]
    Config {
        /// The file, or `built-in` for a description built in code.
        origin: String,
        /// The field path, e.g. `groups[0].joints[3].lower`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// An action holds NaN or infinity. The command is refused and the e-stop engages.
    #[error(
        "step {step} (chunk row {row}), joint `{joint}`: non-finite action value {value}; command refused and e-stop engaged"
    )]
    NonFinite {
        /// Global step number of the sink.
        step: u64,
        /// Row within the chunk.
        row: usize,
        /// Joint the action dimension drives.
        joint: String,
        /// The offending value.
        value: f64,
    },
    /// An action vector does not have the embodiment's action width.
    #[error(
        "step {step} (chunk row {row}): action has {actual} values, the embodiment's action layout has {expected}"
    )]
    ActionWidth {
        /// Global step number of the sink.
        step: u64,
        /// Row within the chunk.
        row: usize,
        /// Width of the action layout.
        expected: usize,
        /// Width received.
        actual: usize,
    },
    /// The e-stop is engaged: no command is sent until `reset`.
    #[error("e-stop engaged ({reason}): commands refused until reset")]
    EStopped {
        /// Why the e-stop engaged.
        reason: String,
    },
    /// A reset position vector is malformed.
    #[error("reset: {0}")]
    Reset(String),
    /// The MCAP writer failed.
    #[error("{}: MCAP write failed: {source}", path.display())]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: mcap::McapError,
    },
    /// The safety layer cannot start from the robot's state: none arrived, or it lacks a
    /// joint, or a position is not finite or outside the joint's limits. Nothing was sent.
    #[error(
        "cannot start: {0} (the safety layer starts from the robot's measured positions; nothing was sent)"
    )]
    Anchor(String),
    /// A state from the robot is malformed (does not decode, lacks a joint) or holds NaN or
    /// infinity: no state to act on. A deployment holds, records the event and stops.
    #[error("robot state: {0}")]
    BadState(String),
    /// The transport cannot take more commands (finished, disconnected, ...).
    #[error("transport: {0}")]
    Transport(String),
    /// The policy a deployment drives failed outside a tick (its reset).
    #[error("policy: {0}")]
    Policy(String),
}

/// Result alias of the robot sink.
pub type Result<T> = std::result::Result<T, Error>;
