//! The dataset writer: one thread owns the [`LeRobotWriter`] and appends spooled uploads in the
//! order they were accepted, so appends are serialised without a lock around the dataset.
//!
//! It takes every command queued at the moment (group commit), adds the episodes, and commits
//! once, staging the ingest ledger and, when it changed, the closing record
//! (`meta/stellar_stream.json`) into the same commit. A task reaching `--episodes-per-task`
//! episodes is closed in that commit too. Only after the commit are the spool files removed;
//! a kill in between leaves spool files whose ids the ledger lists, which the next start
//! removes without appending them again.

use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};

use stellar_data::{Episode, Task};
use stellar_lerobot::LeRobotWriter;
use stellar_mcap::{Recording, RecordingLayout, RecordingLimits, read_recording_with};

use crate::error::{Error, Result};
use crate::ledger::{LEDGER_FILE, Ledger, LedgerEntry};
use crate::registry::{EpisodeState, Registry};
use crate::spool::{Spool, SpoolEntry};
use crate::stream::{STREAM_RECORD_FILE, StreamRecord};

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
    pub ledger: Ledger,
    pub record: StreamRecord,
    pub episodes_per_task: Option<usize>,
}

type Replies = Vec<(
    tokio::sync::oneshot::Sender<std::result::Result<StreamRecord, String>>,
    std::result::Result<(), String>,
)>;

impl DatasetWriter {
    fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        self.registry.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs until every sender is gone (shutdown), or a write fails (reported in the registry;
    /// what is spooled stays for the next start).
    pub fn run(mut self, rx: Receiver<Command>) {
        while let Ok(first) = rx.recv() {
            let mut batch = vec![first];
            batch.extend(rx.try_iter());
            stellar_data::crash_point("ingest-before-append");
            let mut replies = Vec::new();
            if let Err(e) = self.apply(batch, &mut replies) {
                let message = e.to_string();
                tracing::error!("dataset writer stopped: {message}");
                self.registry().writer_error = Some(message.clone());
                for (reply, _) in replies {
                    let _ = reply.send(Err(message.clone()));
                }
                // Later commands get the error from the registry; drain them so senders
                // waiting on a reply are answered.
                for cmd in rx.try_iter() {
                    if let Command::Close { reply, .. } = cmd {
                        let _ = reply.send(Err(message.clone()));
                    }
                }
                return;
            }
            let record = self.record.clone();
            for (reply, outcome) in replies {
                let _ = reply.send(outcome.map(|()| record.clone()));
            }
        }
        tracing::info!("dataset writer: queue closed, stopping");
    }

    fn apply(&mut self, batch: Vec<Command>, replies: &mut Replies) -> Result<()> {
        let mut appended: Vec<LedgerEntry> = Vec::new();
        let mut record_changed = false;
        let mut counts: std::collections::HashMap<String, usize> = Default::default();
        for cmd in batch {
            match cmd {
                Command::Append(entry) => {
                    if self.ledger.episodes.iter().any(|e| e.id == entry.id)
                        || appended.iter().any(|e| e.id == entry.id)
                    {
                        self.spool.remove(&entry.id)?;
                        continue;
                    }
                    let row = self.add(&entry)?;
                    let n = counts.entry(row.task.clone()).or_insert_with(|| {
                        self.registry()
                            .tasks
                            .get(&row.task)
                            .map_or(0, |c| c.appended)
                    });
                    *n += 1;
                    if self.episodes_per_task.is_some_and(|k| *n >= k) {
                        record_changed |= self.record.close(&row.task);
                    }
                    appended.push(row);
                }
                Command::Close { tasks, end, reply } => {
                    for t in &tasks {
                        record_changed |= self.record.close(t);
                    }
                    if end && !self.record.ended {
                        self.record.ended = true;
                        record_changed = true;
                    }
                    replies.push((reply, Ok(())));
                }
            }
        }
        if appended.is_empty() && !record_changed {
            return Ok(());
        }
        let Some(writer) = self.writer.as_mut() else {
            // Only a close of a dataset not yet created: nothing to commit into; the record
            // goes into the first commit.
            return Ok(());
        };
        let mut ledger = self.ledger.clone();
        ledger.episodes.extend(appended.iter().cloned());
        writer.stage_meta_file(LEDGER_FILE, ledger.to_bytes())?;
        if record_changed || writer.committed_episodes() == 0 {
            writer.stage_meta_file(STREAM_RECORD_FILE, self.record.to_bytes())?;
        }
        stellar_data::crash_point("ingest-before-commit");
        writer.commit()?;
        self.ledger = ledger;
        {
            let mut reg = self.registry();
            for row in &appended {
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
        for row in &appended {
            self.spool.remove(&row.id)?;
        }
        tracing::info!(
            appended = appended.len(),
            episodes = self.ledger.episodes.len(),
            "dataset committed"
        );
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
            let cfg = emb.writer_config();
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
