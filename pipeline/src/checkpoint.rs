//! Checkpoints at task boundaries and `stellar run --resume`.
//!
//! After each task (learning and its evaluation row) a run writes
//!
//! ```text
//! <out>/checkpoints/<variant>_seed<seed>/
//!   task_<m>/manifest.json       this format: identity of the run, rows of R so far, file sizes
//!   task_<m>/policy.safetensors  the policy's parameters (stellar-policy's checkpoint format)
//!   task_<m>/knowledge.json      memoVB's complete state (variants with a knowledge space)
//!   task_<m>/skills.json         TS-Stellar: every task's skill latents (the HDP is refitted)
//!   task_<m>/replay.safetensors  the replay buffer, images included (stellar-replay's format)
//!   latest                       one line: the name of the last complete `task_<m>` folder
//! ```
//!
//! Writing is atomic: a folder is filled under a temporary name and renamed into place, then
//! `latest` is replaced by a rename, so a kill at any moment leaves `latest` pointing at a
//! complete checkpoint. A resume checks the manifest against the run being resumed (format
//! version, configuration hash, variant, seed, dataset, task order) and every file's size and
//! hash before anything is loaded; a mismatch is an error naming the file and the field.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use stellar_data::Task;
use stellar_knowledge::MemoVb;
use stellar_policy::TextEncoder;
use stellar_trainer::{ContinualTrainer, SkillKnowledge};

use crate::config::StellarConfig;
use crate::dataflow::StageResult;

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
    /// Every other file of the checkpoint folder.
    pub files: BTreeMap<String, FileEntry>,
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

fn task_label(t: &Task) -> String {
    t.name.clone().unwrap_or_else(|| t.instruction.clone())
}

impl RunIdentity {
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

    /// An error naming `manifest` and the first field where `stored` differs from `self`.
    fn check(&self, stored: &Self, manifest: &Path) -> anyhow::Result<()> {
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
        Self { dir, run, tasks }
    }

    /// The folder holding this run's checkpoints.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes the checkpoint after `stages` (every stage so far, in order) atomically and
    /// points `latest` at it; returns its folder.
    pub fn write<E: TextEncoder>(
        &self,
        trainer: &ContinualTrainer<E>,
        stages: &[StageResult],
    ) -> anyhow::Result<PathBuf> {
        let m = stages
            .len()
            .checked_sub(1)
            .ok_or_else(|| anyhow::anyhow!("a checkpoint needs at least one finished task"))?;
        std::fs::create_dir_all(&self.dir).map_err(io_err(&self.dir, "creating"))?;
        let name = format!("task_{m}");
        let tmp = self.dir.join(format!(".{name}.partial"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp, "removing"))?;
        }
        std::fs::create_dir_all(&tmp).map_err(io_err(&tmp, "creating"))?;
        let mut files = BTreeMap::new();
        let policy = tmp.join(POLICY);
        stellar_policy::checkpoint::save(trainer.policy(), &policy)?;
        files.insert(POLICY.to_string(), entry_of(&policy)?);
        if let Some(ks) = trainer.knowledge() {
            let path = tmp.join(KNOWLEDGE);
            ks.save_state(&path)?;
            files.insert(KNOWLEDGE.to_string(), entry_of(&path)?);
        }
        if let Some(skills) = trainer.skills() {
            let path = tmp.join(SKILLS);
            skills.save_state(&path)?;
            files.insert(SKILLS.to_string(), entry_of(&path)?);
        }
        let replay = tmp.join(REPLAY);
        stellar_replay::save_replay(trainer.replay(), &replay)?;
        files.insert(REPLAY.to_string(), entry_of(&replay)?);
        let manifest = Manifest {
            format_version: FORMAT_VERSION,
            run: self.run.clone(),
            tasks_done: stages.len(),
            rows: stages.iter().map(|s| s.row.clone()).collect(),
            files,
        };
        let manifest_path = tmp.join(MANIFEST);
        let json = serde_json::to_vec_pretty(&manifest)?;
        std::fs::write(&manifest_path, json).map_err(io_err(&manifest_path, "writing"))?;
        for file in manifest.files.keys().map(String::as_str).chain([MANIFEST]) {
            sync_file(&tmp.join(file))?;
        }
        let done = self.dir.join(&name);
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
        let m: usize = name
            .strip_prefix("task_")
            .and_then(|n| n.parse().ok())
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: `{name}` is not a checkpoint folder name (task_<m>)",
                    pointer.display()
                )
            })?;
        let dir = self.dir.join(&name);
        let manifest = self.read_manifest(&dir, m)?;
        let stages = manifest
            .rows
            .iter()
            .enumerate()
            .map(|(stage, row)| StageResult {
                stage,
                task: self.tasks[stage].clone(),
                row: row.clone(),
            })
            .collect();
        Ok(Some(Resume {
            dir,
            manifest,
            stages,
        }))
    }

    fn read_manifest(&self, dir: &Path, m: usize) -> anyhow::Result<Manifest> {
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
        self.run.check(&manifest.run, &path)?;
        if manifest.tasks_done != m + 1 || manifest.tasks_done > self.tasks.len() {
            anyhow::bail!(
                "{}: field `tasks_done` is {} but the folder is task_{m} of a {}-task run",
                path.display(),
                manifest.tasks_done,
                self.tasks.len()
            );
        }
        let rows_ok = manifest.rows.len() == manifest.tasks_done
            && manifest
                .rows
                .iter()
                .enumerate()
                .all(|(i, r)| r.len() == i + 1 && r.iter().all(|v| (0.0..=1.0).contains(v)));
        if !rows_ok {
            anyhow::bail!(
                "{}: field `rows` must hold {} rows, row i with i + 1 rates in [0, 1]",
                path.display(),
                manifest.tasks_done
            );
        }
        for required in [POLICY, REPLAY] {
            if !manifest.files.contains_key(required) {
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

/// Loads the checkpoint in `dir` into `trainer` (policy, knowledge space, replay buffer).
pub fn restore_trainer<E: TextEncoder>(
    trainer: &mut ContinualTrainer<E>,
    dir: &Path,
) -> anyhow::Result<()> {
    let device = Some(trainer.policy().config().device);
    let policy = stellar_policy::checkpoint::load(&dir.join(POLICY), device)?;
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
    trainer
        .restore_state(policy, knowledge, skills, replay)
        .map_err(|e| anyhow::anyhow!("restoring {}: {e}", dir.display()))
}
