//! Where the dataflow's tasks come from: a fixed list of a recorded dataset's tasks, or an
//! open stream that follows a dataset as episodes and tasks are appended to it.
//!
//! An open stream (`stellar run --follow`) takes the dataset's tasks in the order they appear
//! in its task table. A task is complete when `--episodes-per-task N` of its episodes have
//! arrived (the first N, by position in the dataset, are learned; later ones are ignored, so a
//! run does not depend on when it looked), or when a closing record lists it: the file
//! `meta/stellar_stream.json` (`{"closed": [instructions...], "ended": false}`, replaced
//! atomically by `stellar close`). The stream ends once the record says `"ended": true` and
//! every task in the dataset is closed and learned; until then a run waits (polling once a
//! second, without spinning).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use stellar_data::Task;
use stellar_lerobot::LeRobotDataset;

use crate::dataflow::TaskEpisodes;

/// What the feed says about the task at a position.
#[derive(Debug, Clone, PartialEq)]
pub enum FeedPoll {
    /// The task is complete: its episodes can be read.
    Ready(Task),
    /// Not yet known or not yet complete.
    Pending,
    /// The stream has ended before this position.
    Ended,
}

/// A source of tasks for the dataflow.
pub trait TaskFeed: Send + Sync {
    /// The task at stream position `position`, if it is complete (never blocks).
    fn poll(&self, position: usize) -> anyhow::Result<FeedPoll>;
    /// Worker `worker` of `workers`'s shard of `task`'s episodes.
    fn episodes(&self, task: &Task, worker: usize, workers: usize) -> TaskEpisodes;
}

/// The episodes of `task` in `dataset` (at most the first `limit`), worker `worker`'s shard
/// (positions `p % workers == worker`).
fn shard(
    dataset: &Path,
    task: &Task,
    limit: Option<usize>,
    worker: usize,
    workers: usize,
) -> TaskEpisodes {
    let ds = match LeRobotDataset::open(dataset) {
        Ok(ds) => ds,
        Err(e) => return Box::new(std::iter::once(Err(e.to_string()))),
    };
    let positions: Vec<usize> = ds
        .episodes()
        .iter()
        .enumerate()
        .filter(|(_, m)| m.tasks.contains(&task.instruction))
        .map(|(p, _)| p)
        .take(limit.unwrap_or(usize::MAX))
        .filter(|p| p % workers.max(1) == worker)
        .collect();
    Box::new(
        positions
            .into_iter()
            .map(move |p| ds.read_episode(p).map_err(|e| e.to_string())),
    )
}

/// A fixed list of a dataset's tasks, in learning order, from position `first` on.
#[derive(Debug, Clone)]
pub struct DatasetTasks {
    /// The dataset.
    pub dataset: PathBuf,
    /// Every task of the stream, in order (positions before `first` are done already).
    pub tasks: Vec<Task>,
}

impl TaskFeed for DatasetTasks {
    fn poll(&self, position: usize) -> anyhow::Result<FeedPoll> {
        Ok(match self.tasks.get(position) {
            Some(t) => FeedPoll::Ready(t.clone()),
            None => FeedPoll::Ended,
        })
    }

    fn episodes(&self, task: &Task, worker: usize, workers: usize) -> TaskEpisodes {
        shard(&self.dataset, task, None, worker, workers)
    }
}

/// Every task of a dataset pooled in one stage (the multitask bound).
#[derive(Debug, Clone)]
pub struct PooledTasks {
    /// The dataset.
    pub dataset: PathBuf,
    /// The tasks pooled, in order.
    pub tasks: Vec<Task>,
    /// The pooled stage's task.
    pub pooled: Task,
}

impl TaskFeed for PooledTasks {
    fn poll(&self, position: usize) -> anyhow::Result<FeedPoll> {
        Ok(if position == 0 {
            FeedPoll::Ready(self.pooled.clone())
        } else {
            FeedPoll::Ended
        })
    }

    fn episodes(&self, _: &Task, worker: usize, workers: usize) -> TaskEpisodes {
        let (dataset, tasks) = (self.dataset.clone(), self.tasks.clone());
        Box::new(
            tasks
                .into_iter()
                .flat_map(move |t| shard(&dataset, &t, None, worker, workers)),
        )
    }
}

/// The closing record of an open stream: `meta/stellar_stream.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamRecord {
    /// Instructions of the tasks that are complete.
    #[serde(default)]
    pub closed: Vec<String>,
    /// No task will be added after the ones in the dataset.
    #[serde(default)]
    pub ended: bool,
}

/// The closing record's path in a dataset.
pub fn stream_record_path(dataset: &Path) -> PathBuf {
    dataset.join("meta").join("stellar_stream.json")
}

impl StreamRecord {
    /// Reads the record of `dataset` (an empty record when there is none); errors name the
    /// file.
    pub fn load(dataset: &Path) -> anyhow::Result<Self> {
        let path = stream_record_path(dataset);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map_err(|e| anyhow::anyhow!("{}: not a stream record: {e}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(anyhow::anyhow!("reading {}: {e}", path.display())),
        }
    }

    /// Writes the record atomically (a temporary file renamed over the old one).
    pub fn save(&self, dataset: &Path) -> anyhow::Result<()> {
        let path = stream_record_path(dataset);
        let tmp = path.with_extension("json.partial");
        std::fs::write(&tmp, serde_json::to_vec_pretty(self)?)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &path)
            .map_err(|e| anyhow::anyhow!("renaming into {}: {e}", path.display()))
    }
}

/// An open stream over a dataset that grows while the run learns.
#[derive(Debug)]
pub struct FollowDataset {
    dataset: PathBuf,
    episodes_per_task: Option<usize>,
    poll_every: Duration,
    last_poll: Mutex<Option<Instant>>,
}

impl FollowDataset {
    /// Follows `dataset`; a task is complete after `episodes_per_task` episodes (when given)
    /// or when the closing record lists it.
    pub fn new(dataset: PathBuf, episodes_per_task: Option<usize>) -> Self {
        Self {
            dataset,
            episodes_per_task,
            poll_every: Duration::from_secs(1),
            last_poll: Mutex::new(None),
        }
    }

    /// Looks at the dataset once: the task at `position` if complete.
    pub fn look(&self, position: usize) -> anyhow::Result<FeedPoll> {
        let record = StreamRecord::load(&self.dataset)?;
        // A dataset not yet created (or between its first writes) has no tasks yet.
        let ds = match LeRobotDataset::open(&self.dataset) {
            Ok(ds) => ds,
            Err(_) if !self.dataset.join("meta").join("info.json").exists() => {
                return Ok(FeedPoll::Pending);
            }
            Err(e) => return Err(e.into()),
        };
        let tasks = &ds.spec().tasks;
        let Some(task) = tasks.get(position) else {
            return Ok(if record.ended {
                FeedPoll::Ended
            } else {
                FeedPoll::Pending
            });
        };
        let arrived = ds
            .episodes()
            .iter()
            .filter(|m| m.tasks.contains(&task.instruction))
            .count();
        let by_count = self.episodes_per_task.is_some_and(|n| arrived >= n);
        let closed = record.closed.contains(&task.instruction);
        Ok(if (by_count || closed) && arrived > 0 {
            FeedPoll::Ready(task.clone())
        } else if closed {
            anyhow::bail!(
                "{}: task `{}` is closed but has no episodes",
                stream_record_path(&self.dataset).display(),
                task.instruction
            )
        } else {
            FeedPoll::Pending
        })
    }
}

impl TaskFeed for FollowDataset {
    fn poll(&self, position: usize) -> anyhow::Result<FeedPoll> {
        {
            let mut last = self.last_poll.lock().unwrap_or_else(|p| p.into_inner());
            if last.is_some_and(|t| t.elapsed() < self.poll_every) {
                return Ok(FeedPoll::Pending);
            }
            *last = Some(Instant::now());
        }
        self.look(position)
    }

    fn episodes(&self, task: &Task, worker: usize, workers: usize) -> TaskEpisodes {
        shard(&self.dataset, task, self.episodes_per_task, worker, workers)
    }
}
