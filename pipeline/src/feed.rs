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

use stellar_data::{Episode, Task};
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

/// The positions in `ds` of `task`'s episodes (at most the first `limit`), split into those
/// to learn from and those held out for offline evaluation (the last `eval.holdout`
/// fraction, when `holdout` is given).
pub fn task_split(
    ds: &LeRobotDataset,
    task: &Task,
    limit: Option<usize>,
    holdout: Option<f64>,
) -> anyhow::Result<(Vec<usize>, Vec<usize>)> {
    // By the task's index where the dataset tells tasks apart by name (two scenes with one
    // instruction), else by its text.
    let mut learn: Vec<usize> = ds
        .episodes_of(task)
        .into_iter()
        .take(limit.unwrap_or(usize::MAX))
        .collect();
    let Some(fraction) = holdout else {
        return Ok((learn, Vec::new()));
    };
    let name = task.name.as_deref().unwrap_or(&task.instruction);
    let k = stellar_eval::held_out_count(fraction, learn.len(), name)
        .map_err(|e| anyhow::anyhow!("{}: {e}", ds.root().display()))?;
    let held = learn.split_off(learn.len() - k);
    Ok((learn, held))
}

/// The episodes of `task` in `dataset` to learn from (at most the first `limit`, without the
/// held-out ones), worker `worker`'s shard (positions `p % workers == worker`).
fn shard(
    dataset: &Path,
    task: &Task,
    (limit, holdout): (Option<usize>, Option<f64>),
    worker: usize,
    workers: usize,
) -> TaskEpisodes {
    let split = LeRobotDataset::open(dataset)
        .map_err(anyhow::Error::from)
        .and_then(|ds| Ok((task_split(&ds, task, limit, holdout)?, ds)));
    let ((learn, _), ds) = match split {
        Ok(s) => s,
        Err(e) => return Box::new(std::iter::once(Err(format!("{e:#}")))),
    };
    let mine: Vec<usize> = learn
        .into_iter()
        .filter(|p| p % workers.max(1) == worker)
        .collect();
    Box::new(
        mine.into_iter()
            .map(move |p| ds.read_episode(p).map_err(|e| e.to_string())),
    )
}

/// `task`'s held-out episodes (offline evaluation), read from `dataset`.
pub fn held_out_episodes(
    dataset: &Path,
    task: &Task,
    limit: Option<usize>,
    holdout: f64,
) -> anyhow::Result<Vec<Episode>> {
    let ds = LeRobotDataset::open(dataset)?;
    let (_, held) = task_split(&ds, task, limit, Some(holdout))?;
    held.into_iter().map(|p| Ok(ds.read_episode(p)?)).collect()
}

/// A fixed list of a dataset's tasks, in learning order, from position `first` on.
#[derive(Debug, Clone)]
pub struct DatasetTasks {
    /// The dataset.
    pub dataset: PathBuf,
    /// Every task of the stream, in order (positions before `first` are done already).
    pub tasks: Vec<Task>,
    /// Offline evaluation: the fraction of each task's episodes held out of training.
    pub holdout: Option<f64>,
}

impl TaskFeed for DatasetTasks {
    fn poll(&self, position: usize) -> anyhow::Result<FeedPoll> {
        Ok(match self.tasks.get(position) {
            Some(t) => FeedPoll::Ready(t.clone()),
            None => FeedPoll::Ended,
        })
    }

    fn episodes(&self, task: &Task, worker: usize, workers: usize) -> TaskEpisodes {
        shard(&self.dataset, task, (None, self.holdout), worker, workers)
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
    /// Offline evaluation: the fraction of each task's episodes held out of training.
    pub holdout: Option<f64>,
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
        let (dataset, tasks, holdout) = (self.dataset.clone(), self.tasks.clone(), self.holdout);
        Box::new(
            tasks
                .into_iter()
                .flat_map(move |t| shard(&dataset, &t, (None, holdout), worker, workers)),
        )
    }
}

pub use stellar_ingest::{StreamRecord, stream_record_path};

/// An open stream over a dataset that grows while the run learns.
#[derive(Debug)]
pub struct FollowDataset {
    dataset: PathBuf,
    episodes_per_task: Option<usize>,
    holdout: Option<f64>,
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
            holdout: None,
            poll_every: Duration::from_secs(1),
            last_poll: Mutex::new(None),
        }
    }

    /// Holds out the last `fraction` of each task's episodes for offline evaluation.
    pub fn with_holdout(mut self, fraction: Option<f64>) -> Self {
        self.holdout = fraction;
        self
    }

    /// Looks at the dataset once: the task at `position` if complete (an error when offline
    /// evaluation would leave it nothing to learn from).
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
        let arrived = ds.episodes_of(task).len();
        let by_count = self.episodes_per_task.is_some_and(|n| arrived >= n);
        let closed = record.closed.contains(&task.instruction);
        Ok(if (by_count || closed) && arrived > 0 {
            task_split(&ds, task, self.episodes_per_task, self.holdout)?;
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
        shard(
            &self.dataset,
            task,
            (self.episodes_per_task, self.holdout),
            worker,
            workers,
        )
    }
}
