//! Checkpoints at task boundaries and inside tasks, and `stellar run --resume`.
//!
//! After each task (learning and its evaluation row) a run writes
//!
//! ```text
//! <out>/checkpoints/<variant>_seed<seed>/
//!   task_<m>/manifest.json       this format: identity of the run, rows of R so far, file sizes
//!   task_<m>/policy.safetensors  the policy's parameters (stellar-policy's checkpoint format)
//!   task_<m>/knowledge.json      memoVB's complete state (variants with a knowledge space)
//!   task_<m>/skills.json         TS-Stellar: the skill space's state
//!   task_<m>/replay.safetensors  the replay buffer, images included (stellar-replay's format)
//!   in_task_<m>_step_<n>/        inside task m, before its step n (`train.checkpoint_every`):
//!                                the same files plus optimizer.safetensors (AdamW's moments
//!                                and step count); the manifest's `in_task` says how far the
//!                                task was, and its replay buffer is the one before the task
//!   latest                       one line: the name of the last complete checkpoint folder
//! ```
//!
//! Writing is atomic: a folder is filled under a temporary name and renamed into place, then
//! `latest` is replaced by a rename, so a kill at any moment leaves `latest` pointing at a
//! complete checkpoint; checkpoints inside a task are removed once a later one of the task, or
//! the task's own, is written. A resume checks the manifest against the run being resumed
//! (format version, configuration hash, variant, seed, dataset, task order) and every file's
//! size and hash before anything is loaded; a mismatch is an error naming the file and the
//! field. Resumed inside a task, the run goes on from step n with the optimiser's state, and
//! since every step's random stream comes from (seed, task, step) it ends where the
//! uninterrupted run ends, bit for bit.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use stellar_data::Task;
use stellar_knowledge::{MemoVb, MemoVbState, SkillKnowledge, SkillState};
use stellar_policy::StellarPolicy;
use stellar_replay::ReplayBuffer;
use stellar_report::Measure;
use stellar_trainer::TaskProgress;

use crate::config::StellarConfig;
use crate::dataflow::StageResult;

/// Everything a checkpoint holds of the learner, each part from the stage that owns it: the
/// policy's bytes from `train`, the knowledge space's state from `knowledge`, the replay
/// buffer from `replay`.
#[derive(Debug, Clone)]
pub struct CheckpointParts {
    /// The policy (stellar-policy's safetensors bytes).
    pub policy: std::sync::Arc<Vec<u8>>,
    /// memoVB's state and TS-Stellar's skill state, for variants with a knowledge space.
    pub knowledge: Option<std::sync::Arc<(MemoVbState, Option<SkillState>)>>,
    /// The replay buffer after the task.
    pub replay: std::sync::Arc<ReplayBuffer>,
}

/// A checkpoint's learner state, loaded and checked.
#[derive(Debug)]
pub struct Restored {
    /// The policy.
    pub policy: StellarPolicy,
    /// The knowledge space's memoVB, if the variant has one.
    pub knowledge: Option<MemoVb>,
    /// TS-Stellar's skill space.
    pub skills: Option<SkillState>,
    /// The replay buffer.
    pub replay: ReplayBuffer,
}

/// Version of the checkpoint layout and manifest.
pub const FORMAT_VERSION: u32 = 1;
/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";
/// The policy's file name.
pub const POLICY: &str = "policy.safetensors";
/// The knowledge space's file name.
pub const KNOWLEDGE: &str = "knowledge.json";
/// TS-Stellar's skill space in a checkpoint folder.
pub const SKILLS: &str = "skills.json";
/// The replay buffer's file name.
pub const REPLAY: &str = "replay.safetensors";
/// AdamW's moments and step count, in a checkpoint inside a task.
pub const OPTIMIZER: &str = "optimizer.safetensors";
/// The pointer to the last complete checkpoint.
pub const LATEST: &str = "latest";

/// Size and content hash of one checkpoint file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Length in bytes.
    pub bytes: u64,
    /// FNV-1a 64 of the content, hex.
    pub fnv1a64: String,
}

/// What identifies a run: a checkpoint resumes only the run that wrote it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunIdentity {
    /// FNV-1a 64 (hex) of the resolved configuration (variant and seed included) as TOML.
    pub config_hash: String,
    /// Variant slug.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// The dataset folder, canonicalised.
    pub dataset: String,
    /// FNV-1a 64 (hex) of the dataset's `meta/info.json` (episode and frame counts, features).
    pub dataset_info_hash: String,
    /// The learned tasks in order (name, else instruction).
    pub tasks: Vec<String>,
}

/// `manifest.json` of one checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The run this checkpoint belongs to.
    pub run: RunIdentity,
    /// Tasks learned and evaluated so far.
    pub tasks_done: usize,
    /// The rows of R so far: row `i` has `i + 1` success rates.
    pub rows: Vec<Vec<f64>>,
    /// The per-episode values behind each cell of `rows` (empty in checkpoints written before
    /// they were kept).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<Vec<Vec<f64>>>,
    /// Every other file of the checkpoint folder.
    pub files: BTreeMap<String, FileEntry>,
    /// Set in a checkpoint taken inside a task: which task and how far it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_task: Option<InTask>,
}

/// Where a checkpoint inside a task stands. Its folder is `in_task_<stage>_step_<n>`; the
/// policy and the optimiser are as they were before step `n`, the knowledge space after the
/// task's last update, and the replay buffer is the one before the task (a resume draws the
/// task's plan from it again, as the uninterrupted run did).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InTask {
    /// Position of the task in the stream (= `tasks_done`).
    pub stage: usize,
    /// Dataset index of the task.
    pub task_index: usize,
    /// How far its optimisation was.
    pub progress: TaskProgress,
    /// The memoVB batches that hold the task's latents (None before its first update).
    pub knowledge_batches: Option<[usize; 2]>,
}

impl InTask {
    /// The folder name of this checkpoint.
    pub fn folder(&self) -> String {
        format!("in_task_{}_step_{}", self.stage, self.progress.next_step)
    }
}

/// A checkpoint found by [`Checkpointer::latest`], checked and ready to restore.
#[derive(Debug, Clone)]
pub struct Resume {
    /// Its folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// The stages it holds, with their rows of R.
    pub stages: Vec<StageResult>,
}

/// FNV-1a 64 of `bytes` (stable across platforms and Rust versions, unlike `DefaultHasher`).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn hex(h: u64) -> String {
    format!("{h:016x}")
}

/// `dataset_info_hash` of an open stream's runs (the dataset grows while they run).
const OPEN_STREAM: &str = "open stream";

fn task_label(t: &Task) -> String {
    t.name.clone().unwrap_or_else(|| t.instruction.clone())
}

impl RunIdentity {
    /// The identity of a run that follows `dataset` as an open stream (`--follow`): the
    /// dataset grows and its task list is open, so neither is part of the identity; the
    /// learned tasks are the dataset's first ones, in order, since a stream only appends.
    pub fn stream(cfg: &StellarConfig, dataset: &Path) -> anyhow::Result<Self> {
        let mut id = Self::new(cfg, dataset, &[])?;
        id.dataset_info_hash = OPEN_STREAM.to_string();
        Ok(id)
    }

    /// The identity of a run of `cfg` (variant and seed set) on `dataset` learning `tasks`.
    pub fn new(cfg: &StellarConfig, dataset: &Path, tasks: &[Task]) -> anyhow::Result<Self> {
        let toml =
            toml::to_string(cfg).map_err(|e| anyhow::anyhow!("hashing the configuration: {e}"))?;
        let canonical = dataset
            .canonicalize()
            .map_err(|e| anyhow::anyhow!("{}: {e}", dataset.display()))?;
        let info = canonical.join("meta").join("info.json");
        let info_hash = match std::fs::read(&info) {
            Ok(bytes) => hex(fnv1a64(&bytes)),
            Err(_) => "none".to_string(),
        };
        Ok(Self {
            config_hash: hex(fnv1a64(toml.as_bytes())),
            variant: cfg.variant.slug().to_string(),
            seed: cfg.seed,
            dataset: canonical.display().to_string(),
            dataset_info_hash: info_hash,
            tasks: tasks.iter().map(task_label).collect(),
        })
    }

    /// An error naming `manifest` and the first field where `stored` differs from `self`. An
    /// open stream's checkpoint names the tasks it learned: they must be the first of `known`
    /// (the dataset's tasks now), in order.
    fn check(&self, stored: &Self, manifest: &Path, known: &[Task]) -> anyhow::Result<()> {
        if self.dataset_info_hash == OPEN_STREAM {
            let known: Vec<String> = known.iter().map(task_label).collect();
            if !known.starts_with(&stored.tasks) {
                anyhow::bail!(
                    "{}: field `run.tasks` is `{}` but the dataset's tasks start `{}`: the \
                     checkpoint learned another stream (remove it, or run without --resume)",
                    manifest.display(),
                    stored.tasks.join(","),
                    known[..stored.tasks.len().min(known.len())].join(",")
                );
            }
            let ours = Self {
                tasks: stored.tasks.clone(),
                ..self.clone()
            };
            return ours.check_fields(stored, manifest);
        }
        self.check_fields(stored, manifest)
    }

    /// An error naming `manifest` and the first field where `stored` differs from `self`.
    fn check_fields(&self, stored: &Self, manifest: &Path) -> anyhow::Result<()> {
        let fields: [(&str, String, String); 6] = [
            (
                "config_hash",
                stored.config_hash.clone(),
                self.config_hash.clone(),
            ),
            ("variant", stored.variant.clone(), self.variant.clone()),
            ("seed", stored.seed.to_string(), self.seed.to_string()),
            ("dataset", stored.dataset.clone(), self.dataset.clone()),
            (
                "dataset_info_hash",
                stored.dataset_info_hash.clone(),
                self.dataset_info_hash.clone(),
            ),
            ("tasks", stored.tasks.join(","), self.tasks.join(",")),
        ];
        for (field, theirs, ours) in fields {
            if theirs != ours {
                anyhow::bail!(
                    "{}: field `run.{field}` is `{theirs}` but this run's is `{ours}`: the \
                     checkpoint belongs to another configuration or dataset (remove it, or run \
                     without --resume)",
                    manifest.display()
                );
            }
        }
        Ok(())
    }
}

/// The checkpoint folder of one (variant, seed) under a report folder.
pub fn run_dir(out: &Path, variant: &str, seed: u64) -> PathBuf {
    out.join("checkpoints")
        .join(format!("{variant}_seed{seed}"))
}

/// Writes and finds the checkpoints of one run.
#[derive(Debug, Clone)]
pub struct Checkpointer {
    dir: PathBuf,
    run: RunIdentity,
    tasks: Vec<Task>,
    measure: Measure,
}

fn io_err(path: &Path, what: &str) -> impl FnOnce(std::io::Error) -> anyhow::Error + use<> {
    let path = path.display().to_string();
    let what = what.to_string();
    move |e| anyhow::anyhow!("{what} {path}: {e}")
}

fn sync_file(path: &Path) -> anyhow::Result<()> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io_err(path, "syncing"))
}

/// Best effort: makes renames inside `dir` durable (not every filesystem supports it).
fn sync_dir(dir: &Path) {
    if let Ok(f) = File::open(dir) {
        let _ = f.sync_all();
    }
}

fn entry_of(path: &Path) -> anyhow::Result<FileEntry> {
    let bytes = std::fs::read(path).map_err(io_err(path, "reading"))?;
    Ok(FileEntry {
        bytes: bytes.len() as u64,
        fnv1a64: hex(fnv1a64(&bytes)),
    })
}

impl Checkpointer {
    /// Checkpoints of `run` (learning `tasks` in order) in `dir`.
    pub fn new(dir: PathBuf, run: RunIdentity, tasks: Vec<Task>) -> Self {
        Self {
            dir,
            run,
            tasks,
            measure: Measure::SuccessRate,
        }
    }

    /// Says what the rows of R in this run's manifests measure (success rates unless set).
    pub fn with_measure(mut self, measure: Measure) -> Self {
        self.measure = measure;
        self
    }

    /// The folder holding this run's checkpoints.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes the checkpoint after `stages` (every stage so far, in order) atomically and
    /// points `latest` at it; returns its folder. Checkpoints taken inside the task are then
    /// superseded and removed.
    pub fn write(
        &self,
        parts: &CheckpointParts,
        stages: &[StageResult],
    ) -> anyhow::Result<PathBuf> {
        let m = stages
            .len()
            .checked_sub(1)
            .ok_or_else(|| anyhow::anyhow!("a checkpoint needs at least one finished task"))?;
        let done = self.write_folder(&format!("task_{m}"), parts, None, stages)?;
        self.remove_in_task(|stage, _| stage <= m);
        Ok(done)
    }

    /// Writes a checkpoint inside task `in_task.stage` (after `stages`, the tasks before it):
    /// `parts.replay` is the buffer before the task, `optimizer` AdamW's state.
    pub fn write_in_task(
        &self,
        parts: &CheckpointParts,
        optimizer: &[u8],
        in_task: InTask,
        stages: &[StageResult],
    ) -> anyhow::Result<PathBuf> {
        if in_task.stage != stages.len() {
            anyhow::bail!(
                "a checkpoint inside task {} needs the {} tasks before it, {} given",
                in_task.stage,
                in_task.stage,
                stages.len()
            );
        }
        let (stage, step) = (in_task.stage, in_task.progress.next_step);
        let done =
            self.write_folder(&in_task.folder(), parts, Some((optimizer, in_task)), stages)?;
        self.remove_in_task(|s, n| s < stage || (s == stage && n < step));
        Ok(done)
    }

    /// Removes the `in_task_<stage>_step_<n>` folders for which `superseded(stage, n)` holds
    /// (best effort: `latest` no longer points at them).
    fn remove_in_task(&self, superseded: impl Fn(usize, usize) -> bool) {
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some((stage, step)) = parse_in_task(&name)
                && superseded(stage, step)
            {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }

    fn write_folder(
        &self,
        name: &str,
        parts: &CheckpointParts,
        in_task: Option<(&[u8], InTask)>,
        stages: &[StageResult],
    ) -> anyhow::Result<PathBuf> {
        std::fs::create_dir_all(&self.dir).map_err(io_err(&self.dir, "creating"))?;
        let tmp = self.dir.join(format!(".{name}.partial"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp, "removing"))?;
        }
        std::fs::create_dir_all(&tmp).map_err(io_err(&tmp, "creating"))?;
        let mut files = BTreeMap::new();
        let mut put = |file: &str, bytes: &[u8]| -> anyhow::Result<()> {
            let path = tmp.join(file);
            std::fs::write(&path, bytes).map_err(io_err(&path, "writing"))?;
            files.insert(
                file.to_string(),
                FileEntry {
                    bytes: bytes.len() as u64,
                    fnv1a64: hex(fnv1a64(bytes)),
                },
            );
            Ok(())
        };
        put(POLICY, &parts.policy)?;
        if let Some(state) = &parts.knowledge {
            put(KNOWLEDGE, &serde_json::to_vec(&state.0)?)?;
            if let Some(skills) = &state.1 {
                put(SKILLS, &serde_json::to_vec(skills)?)?;
            }
        }
        let in_task = match in_task {
            Some((optimizer, record)) => {
                put(OPTIMIZER, optimizer)?;
                Some(record)
            }
            None => None,
        };
        let replay = tmp.join(REPLAY);
        stellar_replay::save_replay(&parts.replay, &replay)?;
        files.insert(REPLAY.to_string(), entry_of(&replay)?);
        // An open stream learns tasks nobody knew at its start: the manifest names them.
        let mut run = self.run.clone();
        if stages.len() > run.tasks.len() {
            run.tasks = stages.iter().map(|s| task_label(&s.task)).collect();
        }
        let manifest = Manifest {
            format_version: FORMAT_VERSION,
            run,
            tasks_done: stages.len(),
            rows: stages.iter().map(|s| s.row.clone()).collect(),
            samples: stages.iter().map(|s| s.samples.clone()).collect(),
            files,
            in_task,
        };
        let manifest_path = tmp.join(MANIFEST);
        let json = serde_json::to_vec_pretty(&manifest)?;
        std::fs::write(&manifest_path, json).map_err(io_err(&manifest_path, "writing"))?;
        for file in manifest.files.keys().map(String::as_str).chain([MANIFEST]) {
            sync_file(&tmp.join(file))?;
        }
        // Every file is written and synced; the rename into place is the commit point.
        stellar_data::crash_point("checkpoint-before-rename");
        let done = self.dir.join(name);
        if done.exists() {
            // A resumed run redoes the task after `latest`; an older copy may be there.
            std::fs::remove_dir_all(&done).map_err(io_err(&done, "removing"))?;
        }
        std::fs::rename(&tmp, &done).map_err(io_err(&done, "renaming into"))?;
        sync_dir(&self.dir);
        let latest_tmp = self.dir.join(format!(".{LATEST}.partial"));
        let mut f = File::create(&latest_tmp).map_err(io_err(&latest_tmp, "creating"))?;
        writeln!(f, "{name}")
            .and_then(|()| f.sync_all())
            .map_err(io_err(&latest_tmp, "writing"))?;
        std::fs::rename(&latest_tmp, self.dir.join(LATEST))
            .map_err(io_err(&self.dir.join(LATEST), "renaming into"))?;
        sync_dir(&self.dir);
        Ok(done)
    }

    /// The last complete checkpoint, checked against this run (None when there is none).
    pub fn latest(&self) -> anyhow::Result<Option<Resume>> {
        let pointer = self.dir.join(LATEST);
        let name = match std::fs::read_to_string(&pointer) {
            Ok(text) => text.trim().to_string(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_err(&pointer, "reading")(e)),
        };
        let (tasks_done, in_task) = folder_position(&name).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: `{name}` is not a checkpoint folder name (task_<m> or \
                 in_task_<m>_step_<n>)",
                pointer.display()
            )
        })?;
        let dir = self.dir.join(&name);
        let manifest = self.read_manifest(&dir, tasks_done)?;
        let at = manifest
            .in_task
            .as_ref()
            .map(|t| (t.stage, t.progress.next_step));
        if at != in_task {
            anyhow::bail!(
                "{}: field `in_task` says {at:?} (task, step), the folder name {in_task:?}",
                dir.join(MANIFEST).display()
            );
        }
        Ok(Some(self.resume_at(dir, manifest)))
    }

    /// A checked checkpoint as a starting point: its rows of R are the first stages.
    fn resume_at(&self, dir: PathBuf, manifest: Manifest) -> Resume {
        let stages = manifest
            .rows
            .iter()
            .zip(&self.tasks)
            .enumerate()
            .map(|(stage, (row, task))| StageResult {
                stage,
                task: task.clone(),
                row: row.clone(),
                samples: manifest.samples.get(stage).cloned().unwrap_or_default(),
            })
            .collect();
        Resume {
            dir,
            manifest,
            stages,
        }
    }

    /// The last complete checkpoint of another run's checkpoint folder `from`, to learn the
    /// tasks it has not seen (`stellar continue`): the same configuration, variant and seed,
    /// and its tasks the first tasks of this run (a task is the same task when its name, else
    /// its instruction, is); the dataset may differ (a dataset with more tasks).
    pub fn continue_from(&self, from: &Path) -> anyhow::Result<Resume> {
        let pointer = from.join(LATEST);
        let name = std::fs::read_to_string(&pointer).map_err(io_err(
            &pointer,
            "reading (is it a finished run's checkpoint folder?)",
        ))?;
        let name = name.trim();
        if parse_in_task(name).is_some() {
            anyhow::bail!(
                "{}: the run stopped inside a task (`{name}`): finish it with `stellar run \
                 --resume` first, then continue",
                pointer.display()
            );
        }
        let dir = from.join(name);
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path, "reading"))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a checkpoint manifest: {e}", path.display()))?;
        let (stored, ours) = (&manifest.run, &self.run);
        for (field, theirs, mine) in [
            ("config_hash", &stored.config_hash, &ours.config_hash),
            ("variant", &stored.variant, &ours.variant),
        ] {
            if theirs != mine {
                anyhow::bail!(
                    "{}: field `run.{field}` is `{theirs}` but this run's is `{mine}`: continue \
                     with the configuration the run was made with",
                    path.display()
                );
            }
        }
        if stored.seed != ours.seed {
            anyhow::bail!(
                "{}: field `run.seed` is {} but this run's is {}",
                path.display(),
                stored.seed,
                ours.seed
            );
        }
        let done = manifest.tasks_done;
        if done > ours.tasks.len()
            || done > stored.tasks.len()
            || stored.tasks[..done] != ours.tasks[..done]
        {
            anyhow::bail!(
                "{}: field `run.tasks` starts {:?}, but the dataset's tasks start {:?}: a \
                 continued run must see the learned tasks first, in the same order",
                path.display(),
                &stored.tasks[..done.min(stored.tasks.len())],
                &ours.tasks[..done.min(ours.tasks.len())],
            );
        }
        let other = Checkpointer::new(from.to_path_buf(), stored.clone(), self.tasks.clone())
            .with_measure(self.measure);
        if done == 0 {
            anyhow::bail!("{}: field `tasks_done` is 0", path.display());
        }
        let manifest = other.read_manifest(&dir, done)?;
        Ok(self.resume_at(dir, manifest))
    }

    fn read_manifest(&self, dir: &Path, tasks_done: usize) -> anyhow::Result<Manifest> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path, "reading"))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a checkpoint manifest: {e}", path.display()))?;
        if manifest.format_version != FORMAT_VERSION {
            anyhow::bail!(
                "{}: field `format_version` is {}, this build reads {FORMAT_VERSION}",
                path.display(),
                manifest.format_version
            );
        }
        self.run.check(&manifest.run, &path, &self.tasks)?;
        if manifest.tasks_done != tasks_done || manifest.tasks_done > self.tasks.len() {
            anyhow::bail!(
                "{}: field `tasks_done` is {} but the folder holds {tasks_done} of a {}-task run",
                path.display(),
                manifest.tasks_done,
                self.tasks.len()
            );
        }
        let measure = self.measure;
        let row_ok = |i: usize, r: &Vec<f64>| match measure {
            Measure::NotEvaluated => r.is_empty(),
            _ => r.len() == i + 1 && r.iter().all(|&v| measure.admits(v)),
        };
        let rows_ok = manifest.rows.len() == manifest.tasks_done
            && manifest.rows.iter().enumerate().all(|(i, r)| row_ok(i, r));
        if !rows_ok {
            anyhow::bail!(
                "{}: field `rows` must hold {} rows, row i with i + 1 values of {} (or none, \
                 for a run that is not evaluated)",
                path.display(),
                manifest.tasks_done,
                measure.slug()
            );
        }
        let in_task_files: &[&str] = if manifest.in_task.is_some() {
            &[OPTIMIZER]
        } else {
            &[]
        };
        for required in [POLICY, REPLAY].iter().chain(in_task_files) {
            if !manifest.files.contains_key(*required) {
                anyhow::bail!("{}: field `files` has no `{required}`", path.display());
            }
        }
        for (file, want) in &manifest.files {
            let got = entry_of(&dir.join(file))?;
            if got.bytes != want.bytes {
                anyhow::bail!(
                    "{}: {} bytes, but {} field `files.{file}.bytes` says {} (truncated or \
                     overwritten)",
                    dir.join(file).display(),
                    got.bytes,
                    path.display(),
                    want.bytes
                );
            }
            if got.fnv1a64 != want.fnv1a64 {
                anyhow::bail!(
                    "{}: content hash {}, but {} field `files.{file}.fnv1a64` says {} (corrupt)",
                    dir.join(file).display(),
                    got.fnv1a64,
                    path.display(),
                    want.fnv1a64
                );
            }
        }
        Ok(manifest)
    }
}

/// The stage and step of an `in_task_<stage>_step_<n>` folder name.
fn parse_in_task(name: &str) -> Option<(usize, usize)> {
    let (stage, step) = name.strip_prefix("in_task_")?.split_once("_step_")?;
    Some((stage.parse().ok()?, step.parse().ok()?))
}

/// Tasks done by a checkpoint folder's name, and (task, step) for one inside a task.
fn folder_position(name: &str) -> Option<(usize, Option<(usize, usize)>)> {
    if let Some((stage, step)) = parse_in_task(name) {
        return Some((stage, Some((stage, step))));
    }
    let m: usize = name.strip_prefix("task_")?.parse().ok()?;
    Some((m + 1, None))
}

/// Loads the learner state of the checkpoint in `dir` (policy, knowledge space, skills,
/// replay buffer); errors name the file.
pub fn load_parts(dir: &Path, device: stellar_policy::DeviceSpec) -> anyhow::Result<Restored> {
    let policy = stellar_policy::checkpoint::load(&dir.join(POLICY), Some(device))?;
    let knowledge_path = dir.join(KNOWLEDGE);
    let knowledge = if knowledge_path.exists() {
        Some(MemoVb::load_state(&knowledge_path)?)
    } else {
        None
    };
    let skills_path = dir.join(SKILLS);
    let skills = if skills_path.exists() {
        Some(SkillKnowledge::load_state(&skills_path)?)
    } else {
        None
    };
    let replay = stellar_replay::load_replay(&dir.join(REPLAY))?;
    Ok(Restored {
        policy,
        knowledge,
        skills,
        replay,
    })
}
