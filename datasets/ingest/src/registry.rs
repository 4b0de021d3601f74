//! The service's in-memory view of its uploads, tasks and robots, behind one mutex: what the
//! HTTP handlers decide on (duplicate? task open? embodiment?) and what the writer updates once
//! episodes are appended. It is rebuilt at start-up from the dataset, its ledger and the spool.

use std::collections::{BTreeMap, HashMap};

use tokio::sync::watch;

use crate::embodiment::Embodiment;
use crate::status::{RobotStatus, StatusReport, TaskState, TaskStatus};

/// The outcome an upload in flight publishes to identical uploads that wait on it.
pub(crate) type Outcome = Option<Result<(), crate::server::Rejection>>;

/// Where one upload (by content id) is.
#[derive(Clone, Debug)]
pub(crate) enum EpisodeState {
    /// Being validated and spooled by a handler; identical uploads wait for its outcome.
    InFlight(watch::Receiver<Outcome>),
    /// On disk in the spool, queued for the writer.
    Spooled {
        /// Instruction.
        task: String,
    },
    /// In the dataset.
    Appended {
        /// Instruction.
        task: String,
        /// Episode index.
        index: usize,
    },
}

/// Per task counts.
#[derive(Clone, Debug, Default)]
pub(crate) struct TaskCounts {
    /// Position in the order tasks were first seen (dataset task order, then arrivals).
    pub order: usize,
    /// Episodes in the dataset.
    pub appended: usize,
    /// Episodes accepted and not yet appended.
    pub pending: usize,
    /// Closed (by request or by reaching `--episodes-per-task`).
    pub closed: bool,
}

/// The registry's state.
#[derive(Debug, Default)]
pub(crate) struct Registry {
    pub embodiment: Option<Embodiment>,
    pub episodes: HashMap<String, EpisodeState>,
    pub tasks: HashMap<String, TaskCounts>,
    pub robots: BTreeMap<String, RobotStatus>,
    pub ended: bool,
    pub writer_error: Option<String>,
    /// `--episodes-per-task`.
    pub episodes_per_task: Option<usize>,
}

impl Registry {
    /// The counts of `task`, created (open, empty) when new.
    pub fn task_mut(&mut self, task: &str) -> &mut TaskCounts {
        let next = self.tasks.len();
        self.tasks
            .entry(task.to_string())
            .or_insert_with(|| TaskCounts {
                order: next,
                ..TaskCounts::default()
            })
    }

    /// The robot's counters, created when new.
    pub fn robot_mut(&mut self, robot: &str) -> &mut RobotStatus {
        self.robots.entry(robot.to_string()).or_default()
    }

    /// Why `task` takes no further episode, if it does not.
    pub fn refuses(&self, task: &str) -> Option<String> {
        let counts = self.tasks.get(task);
        if counts.is_some_and(|c| c.closed) {
            return Some(format!(
                "task `{task}` is closed: it takes no more episodes"
            ));
        }
        if let (Some(n), Some(c)) = (self.episodes_per_task, counts)
            && c.appended + c.pending >= n
        {
            return Some(format!(
                "task `{task}` is complete: it has its {n} episodes (--episodes-per-task)"
            ));
        }
        if self.ended && counts.is_none() {
            return Some(format!(
                "the stream has ended: no new task is taken (`{task}` is not in the dataset)"
            ));
        }
        None
    }

    /// The status report (without the learner's side).
    pub fn report(&self) -> StatusReport {
        let mut tasks: Vec<(&String, &TaskCounts)> = self.tasks.iter().collect();
        tasks.sort_by_key(|(_, c)| (c.appended == 0, c.order));
        StatusReport {
            dataset_episodes: self.tasks.values().map(|c| c.appended).sum(),
            pending: self.tasks.values().map(|c| c.pending).sum(),
            robots: self.robots.clone(),
            tasks: tasks
                .into_iter()
                .map(|(t, c)| TaskStatus {
                    instruction: t.clone(),
                    episodes: c.appended,
                    pending: c.pending,
                    state: if c.closed {
                        TaskState::Closed
                    } else {
                        TaskState::Open
                    },
                })
                .collect(),
            ended: self.ended,
            writer_error: self.writer_error.clone(),
            learner: None,
        }
    }
}
