//! Closed-loop simulators for Stellar behind a small versioned protocol (see `PROTOCOL.md`):
//! a long-lived Python server (`python/stellar_sim_server.py`: Meta-World, and LIBERO in an
//! environment of its own; [`SimBackend`] picks the one that knows a dataset's tasks) and its Rust
//! client [`SimClient`], which implements [`stellar_data::Environment`]; plus the scripted-expert
//! demonstration export to LeRobot v3.0 ([`export_demos`]).

mod client;
mod error;
mod export;
mod locate;
pub mod protocol;
mod tasks;

pub use client::{ExpertRollout, SimClient, SimConfig};
pub use error::{Error, Result};
pub use export::{
    CW10, EXPORT_REPORT_PATH, ExportConfig, ExportEvent, ExportReport, TaskExport, VAL10,
    export_demos, metaworld_action_names, metaworld_state_names,
};
pub use locate::{
    CACHE_ENV, LIBERO_PYTHON_ENV, SERVER_ENV, VENV_ENV, cache_dir, default_libero_python,
    default_python, default_script, ensure_shipped, shipped_server_dir,
};
pub use tasks::{
    LIBERO_SUITES, LiberoTask, SimBackend, libero_by_instruction, libero_by_name, libero_knows,
    libero_task, libero_tasks, metaworld_by_text, metaworld_knows, metaworld_name, resolve_libero,
    why_no_backend,
};
