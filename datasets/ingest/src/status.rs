//! What `GET /v1/status` reports, and the hook through which the learner adds its side.

use std::collections::BTreeMap;
use std::sync::{Arc, RwLock};

use serde::Serialize;

/// Per robot: what it has uploaded.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RobotStatus {
    /// Distinct episodes accepted from it (spooled or in the dataset).
    pub episodes: usize,
    /// Bytes of those uploads.
    pub bytes: u64,
    /// Arrival of its last accepted upload, milliseconds since the Unix epoch.
    pub last_upload_ms: Option<u64>,
    /// Uploads absorbed as duplicates of an accepted one.
    pub duplicates: usize,
    /// Uploads refused (bad recording, closed task, ...).
    pub rejected: usize,
    /// Uploads refused with a 429 before their body was read: the robot had its most uploads
    /// in progress, or sent them faster than its rate (not counted in `rejected`).
    pub throttled: usize,
}

/// Whether a task still takes episodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskState {
    /// Takes episodes.
    Open,
    /// Complete: `--episodes-per-task` reached or closed by request.
    Closed,
}

/// Per task: its episodes and state.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct TaskStatus {
    /// The instruction.
    pub instruction: String,
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Episodes accepted (spooled) and not yet appended.
    pub pending: usize,
    /// Open or closed.
    pub state: TaskState,
}

/// What the learner reports: the pipeline fills it while it trains (see [`LearnerHook`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LearnerStatus {
    /// Tasks learned so far.
    pub tasks_learned: usize,
    /// Components of the knowledge space (K) after the last learned task.
    pub knowledge_components: Option<usize>,
    /// The latest row of the success matrix R (success rate on every task seen so far).
    pub latest_r_row: Option<Vec<f64>>,
    /// Where it comes from (e.g. the checkpoint folder read).
    pub source: Option<String>,
}

/// A shared slot for the learner's status: the service reads it for `/v1/status`, the learner
/// (or whatever watches it) writes it.
#[derive(Clone, Debug, Default)]
pub struct LearnerHook(Arc<RwLock<Option<LearnerStatus>>>);

impl LearnerHook {
    /// Replaces the learner's status.
    pub fn set(&self, status: LearnerStatus) {
        *self.0.write().unwrap_or_else(|e| e.into_inner()) = Some(status);
    }

    /// The learner's status, if one was set (none with `--ingest-only`).
    pub fn get(&self) -> Option<LearnerStatus> {
        self.0.read().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// The answer of `GET /v1/status`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StatusReport {
    /// Episodes in the dataset.
    pub dataset_episodes: usize,
    /// Accepted uploads not yet appended.
    pub pending: usize,
    /// Per robot.
    pub robots: BTreeMap<String, RobotStatus>,
    /// Per task, in the dataset's task order (tasks with only pending episodes last).
    pub tasks: Vec<TaskStatus>,
    /// Whether the stream has ended (no new task is taken).
    pub ended: bool,
    /// A dataset writer failure, when one stopped appending.
    pub writer_error: Option<String>,
    /// The learner's side, when a learner runs.
    pub learner: Option<LearnerStatus>,
}
