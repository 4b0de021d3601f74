//! The dataset writer: one thread owns the [`LeRobotWriter`] and appends spooled uploads in the
//! order they were accepted, so appends are serialised without a lock around the dataset.
//!
//! Appends are batched ([`CommitPolicy`]): each spooled upload is added to the open data file
//! as it arrives, and the dataset is committed only when the batch is due: a task closes (by
//! `--episodes-per-task` or a close request: the learner takes a task once it is complete, so
//! it never waits on the batch), the data file reaches its size limit, no upload has arrived
//! for `idle`, the oldest upload of the batch has waited `max_delay`, or the service stops.
//! Every commit closes its data file, so a fleet uploading without pause fills bounded files
//! (LeRobot's own layout: files up to `data_file_mb`, up to 1000 a chunk) instead of one small
//! file per upload. An upload is durable in the spool from its acknowledgement on; until its
//! batch is committed `GET /v1/episodes/{id}` says `spooled`.
//!
//! A commit first appends the batch's lines to the ingest ledger (`meta/stellar_ingest.jsonl`,
//! synced; only lines of committed episodes count), stages the closing record
//! (`meta/stellar_stream.json`) when it changed, and commits the dataset. Only after the
//! commit are the spool files removed; a kill in between leaves spool files whose ids the
//! ledger lists, which the next start removes without appending them again.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use stellar_data::{Episode, Task};
use stellar_lerobot::LeRobotWriter;
use stellar_mcap::{Recording, RecordingLayout, RecordingLimits, read_recording_with};

use crate::error::{Error, Result};
use crate::ledger::{LEDGER_FILE, Ledger, LedgerEntry};
use crate::registry::{EpisodeState, Registry};
use crate::spool::{Spool, SpoolEntry};
use crate::stream::{STREAM_RECORD_FILE, StreamRecord};

/// When the writer commits a batch of appends, and how large its data files grow.
/// [`Default`] gives the defaults documented on each field.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CommitPolicy {
    /// A data file is closed once it passes this many MiB (LeRobot's `data_files_size_in_mb`,
    /// whose default this is): 100. With LeRobot's 1000 files a chunk, a chunk holds 100 GB.
    pub data_file_mb: usize,
    /// Commit once no upload has arrived for this long. Default 500 ms: an upload that comes
    /// alone (a test, a quiet fleet) is in the dataset within a second, while a fleet uploading
    /// without pause (uploads arriving milliseconds apart) is batched.
    pub idle: Duration,
    /// The longest an accepted upload waits, spooled, for its batch's commit. Default 30 s:
    /// a fleet uploading without pause makes a data file every 30 s at most (2,880 a day, three
    /// chunks), while no reader waits long; the learner takes a task when it closes, which
    /// commits at once.
    pub max_delay: Duration,
}

impl Default for CommitPolicy {
    fn default() -> Self {
        Self {
            data_file_mb: 100,
            idle: Duration::from_millis(500),
            max_delay: Duration::from_secs(30),
        }
    }
}

/// What the writer is asked to do.
pub(crate) enum Command {
    /// Append a spooled upload.
    Append(SpoolEntry),
    /// Close tasks (instructions) and / or end the stream; replies once committed.
    Close {
        tasks: Vec<String>,
        end: bool,
        reply: tokio::sync::oneshot::Sender<std::result::Result<StreamRecord, String>>,
    },
}

/// The writer's state.
pub(crate) struct DatasetWriter {
    pub dataset: PathBuf,
    pub spool: Arc<Spool>,
    pub layout: RecordingLayout,
    /// The limits the upload was accepted under (a looser default would refuse nothing the
    /// service accepted, a tighter one would stop the writer on an accepted upload).
    pub limits: RecordingLimits,
    pub registry: Arc<Mutex<Registry>>,
    /// Open on an existing dataset; created with the first episode otherwise.
    pub writer: Option<LeRobotWriter>,
    /// Ids of the uploads the committed dataset holds.
    pub committed: HashSet<String>,
    pub record: StreamRecord,
    pub episodes_per_task: Option<usize>,
    pub policy: CommitPolicy,
}

type Reply = tokio::sync::oneshot::Sender<std::result::Result<StreamRecord, String>>;

/// Appends added to the writer and not yet committed.
#[derive(Default)]
struct Batch {
    appended: Vec<LedgerEntry>,
    ids: HashSet<String>,
    /// Episodes per task in the batch.
    per_task: HashMap<String, usize>,
    record_changed: bool,
    replies: Vec<Reply>,
    /// When its first command came.
    since: Option<Instant>,
}

impl Batch {
    fn is_empty(&self) -> bool {
        self.since.is_none()
    }
}

impl DatasetWriter {
    fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        self.registry.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs until every sender is gone (shutdown, after committing what is pending), or a
    /// write fails (reported in the registry; what is spooled stays for the next start).
    pub fn run(mut self, rx: Receiver<Command>) {
        let mut batch = Batch::default();
        loop {
            let next = match batch.since {
                None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
                Some(since) => {
                    let left = self.policy.max_delay.saturating_sub(since.elapsed());
                    rx.recv_timeout(self.policy.idle.min(left))
                }
            };
            let stopping = matches!(next, Err(RecvTimeoutError::Disconnected));
            let step = match next {
                Ok(cmd) => {
                    if batch.is_empty() {
                        stellar_data::crash_point("ingest-before-append");
                        batch.since = Some(Instant::now());
                    }
                    self.take(cmd, &mut batch).and_then(|()| {
                        if self.due(&batch) {
                            self.commit(&mut batch)
                        } else {
                            Ok(())
                        }
                    })
                }
                // Idle, or the oldest upload has waited long enough, or shutting down.
                Err(_) if !batch.is_empty() => self.commit(&mut batch),
                Err(_) => Ok(()),
            };
            if let Err(e) = step {
                self.fail(&e, batch, &rx);
                return;
            }
            if stopping {
                break;
            }
        }
        tracing::info!("dataset writer: queue closed, stopping");
    }

    /// Reports a failed write and answers whoever waits on a reply.
    fn fail(&self, e: &Error, batch: Batch, rx: &Receiver<Command>) {
        let message = e.to_string();
        tracing::error!("dataset writer stopped: {message}");
        self.registry().writer_error = Some(message.clone());
        for reply in batch.replies {
            let _ = reply.send(Err(message.clone()));
        }
        // Later commands get the error from the registry; drain them so senders waiting on a
        // reply are answered.
        for cmd in rx.try_iter() {
            if let Command::Close { reply, .. } = cmd {
                let _ = reply.send(Err(message.clone()));
            }
        }
    }

    /// Whether the batch must be committed now rather than grow.
    fn due(&self, batch: &Batch) -> bool {
        batch.record_changed
            || !batch.replies.is_empty()
            || self
                .writer
                .as_ref()
                .is_some_and(|w| w.closed_data_files() > 0)
            || batch
                .since
                .is_some_and(|t| t.elapsed() >= self.policy.max_delay)
    }

    /// Adds one command to the batch (an upload to the open data file).
    fn take(&mut self, cmd: Command, batch: &mut Batch) -> Result<()> {
        match cmd {
            Command::Append(entry) => {
                if self.committed.contains(&entry.id) || batch.ids.contains(&entry.id) {
                    if self.committed.contains(&entry.id) {
                        self.spool.remove(&entry.id)?;
                    }
                    return Ok(());
                }
                let row = self.add(&entry)?;
                let in_batch = batch.per_task.entry(row.task.clone()).or_default();
                *in_batch += 1;
                let n = *in_batch
                    + self
                        .registry()
                        .tasks
                        .get(&row.task)
                        .map_or(0, |c| c.appended);
                if self.episodes_per_task.is_some_and(|k| n >= k) {
                    batch.record_changed |= self.record.close(&row.task);
                }
                batch.ids.insert(row.id.clone());
                batch.appended.push(row);
            }
            Command::Close { tasks, end, reply } => {
                for t in &tasks {
                    batch.record_changed |= self.record.close(t);
                }
                if end && !self.record.ended {
                    self.record.ended = true;
                    batch.record_changed = true;
                }
                batch.replies.push(reply);
            }
        }
        Ok(())
    }

    /// Commits the batch: the ledger's lines, the closing record when it changed, the
    /// dataset; then the registry, the spool and the replies.
    fn commit(&mut self, batch: &mut Batch) -> Result<()> {
        let done = std::mem::take(batch);
        let commit_needed = !done.appended.is_empty() || done.record_changed;
        if commit_needed && let Some(writer) = self.writer.as_mut() {
            let first = writer.committed_episodes() == 0 && !self.dataset.join("meta").is_dir();
            if first {
                // A new dataset: its first commit creates `meta/`, the ledger with it.
                writer.stage_meta_file(LEDGER_FILE, Ledger::to_lines(&done.appended))?;
            } else {
                crate::ledger::append(&self.dataset, &done.appended)?;
            }
            if done.record_changed || writer.committed_episodes() == 0 {
                writer.stage_meta_file(STREAM_RECORD_FILE, self.record.to_bytes())?;
            }
            stellar_data::crash_point("ingest-before-commit");
            writer.commit()?;
        }
        // (No writer: only a close of a dataset not yet created, nothing to commit into; the
        // record goes into the first commit.)
        {
            let mut reg = self.registry();
            for row in &done.appended {
                reg.episodes.insert(
                    row.id.clone(),
                    EpisodeState::Appended {
                        task: row.task.clone(),
                        index: row.episode_index,
                    },
                );
                let c = reg.task_mut(&row.task);
                c.appended += 1;
                c.pending = c.pending.saturating_sub(1);
            }
            for t in &self.record.closed {
                reg.task_mut(t).closed = true;
            }
            reg.ended |= self.record.ended;
        }
        for row in &done.appended {
            self.committed.insert(row.id.clone());
            self.spool.remove(&row.id)?;
        }
        if !done.appended.is_empty() {
            tracing::info!(
                appended = done.appended.len(),
                episodes = self.committed.len(),
                "dataset committed"
            );
        }
        let record = self.record.clone();
        for reply in done.replies {
            let _ = reply.send(Ok(record.clone()));
        }
        Ok(())
    }

    /// Reads a spooled upload and adds it to the writer (not yet committed).
    fn add(&mut self, entry: &SpoolEntry) -> Result<LedgerEntry> {
        let path = self.spool.recording_path(&entry.id);
        let rec = read_recording_with(&path, &self.layout, &self.limits)?;
        if self.writer.is_none() {
            let emb = self.registry().embodiment.clone().ok_or_else(|| {
                Error::WriterStopped("no embodiment known for a new dataset".into())
            })?;
            let mut cfg = emb.writer_config();
            cfg.data_file_size_mb = self.policy.data_file_mb;
            self.writer = Some(if self.dataset.join("meta").join("info.json").exists() {
                LeRobotWriter::append(&self.dataset, cfg)?
            } else {
                LeRobotWriter::create(&self.dataset, cfg)?
            });
        }
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| Error::WriterStopped("no writer".into()))?;
        let instruction = rec.instruction.clone();
        let task_index = writer
            .tasks()
            .iter()
            .position(|t| *t == instruction)
            .unwrap_or(writer.tasks().len());
        let index = writer.committed_episodes() + writer.pending_episodes();
        let episode = episode_of(rec, index, task_index, &entry.robot, &entry.id);
        let index = writer.add_episode(&episode)?;
        Ok(LedgerEntry {
            id: entry.id.clone(),
            episode_index: index,
            robot: entry.robot.clone(),
            task: instruction,
            bytes: entry.bytes,
            received_ms: entry.received_ms,
        })
    }
}

/// Episode metadata keys the service writes itself; an upload's own values for them (a key of
/// any MCAP metadata record, or a record of that name) are dropped, so a robot cannot claim to
/// be another or point `source` anywhere.
pub(crate) const OWNED_KEYS: [&str; 2] = ["robot", "source"];

/// The claims an upload's metadata makes on [`OWNED_KEYS`], as `record.key` (a record named
/// like an owned key as `record`).
pub(crate) fn owned_claims(rec: &Recording) -> Vec<String> {
    let mut claims = Vec::new();
    for (name, record) in &rec.metadata {
        if OWNED_KEYS.contains(&name.as_str()) {
            claims.push(name.clone());
        }
        for key in record.keys() {
            if OWNED_KEYS.contains(&key.as_str()) {
                claims.push(format!("{name}.{key}"));
            }
        }
    }
    claims
}

/// The episode an accepted upload becomes: the recording's frames and metadata, less its
/// claims on [`OWNED_KEYS`], with `robot` (the robot whose token uploaded it) and `source`
/// (the upload's content id; not the server's spool path, which says nothing to a reader of
/// the dataset and changes with the deployment) written by the service.
pub(crate) fn episode_of(
    mut rec: Recording,
    index: usize,
    task_index: usize,
    robot: &str,
    id: &str,
) -> Episode {
    rec.metadata
        .retain(|name, _| !OWNED_KEYS.contains(&name.as_str()));
    for record in rec.metadata.values_mut() {
        record.retain(|key, _| !OWNED_KEYS.contains(&key.as_str()));
    }
    let instruction = rec.instruction.clone();
    let mut episode = rec.into_episode(
        index,
        Task {
            index: task_index,
            instruction,
            name: None,
        },
    );
    episode
        .metadata
        .insert("robot".into(), serde_json::Value::String(robot.to_string()));
    episode.metadata.insert(
        "source".into(),
        serde_json::Value::String(format!("stellar-ingest upload {id}")),
    );
    episode
}
