//! A trained policy as `stellar deploy` runs it: a task checkpoint of `stellar run` loaded
//! the way its run evaluated it (the policy, the knowledge priors of its last update, the
//! run's torch threads), and driven as a [`ChunkSource`] of the robot sink's loop.
//!
//! The checkpoint folder is `<out>/checkpoints/<variant>_seed<seed>/task_<m>/` (or the
//! `<variant>_seed<seed>` folder, which means its `latest`); the run's resolved configuration
//! is `<out>/config.toml`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use stellar_data::{Observation, Task};
use stellar_eval::ChunkPolicy;
use stellar_knowledge::{KnowledgeIndex, KnowledgeSpace};
use stellar_policy::MiniLm;
use stellar_replay::ChunkSample;
use stellar_robot::{ChunkSource, RobotObservation};
use stellar_trainer::{PolicyModel, install_restored, space_kind};

use crate::checkpoint::{LATEST, MANIFEST, Manifest, load_parts};
use crate::config::StellarConfig;
use crate::setup::knowledge_config;

/// A task checkpoint, loaded.
pub struct DeployedCheckpoint {
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// Its manifest (the run, its rows of R).
    pub manifest: Manifest,
    /// The run's configuration.
    pub config: StellarConfig,
    /// The policy with its text encoder and knowledge priors.
    pub model: PolicyModel<MiniLm>,
    /// The task-level knowledge space's index (variants that have one).
    pub index: Option<KnowledgeIndex>,
}

impl std::fmt::Debug for DeployedCheckpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeployedCheckpoint")
            .field("dir", &self.dir)
            .field("tasks", &self.manifest.run.tasks)
            .finish_non_exhaustive()
    }
}

/// The task checkpoint folder `given` names: itself when it has a manifest, else the one
/// its `latest` names (a `<variant>_seed<seed>` folder).
pub fn checkpoint_folder(given: &Path) -> anyhow::Result<PathBuf> {
    if given.join(MANIFEST).is_file() {
        return Ok(given.to_path_buf());
    }
    let pointer = given.join(LATEST);
    let name = std::fs::read_to_string(&pointer).map_err(|e| {
        anyhow::anyhow!(
            "{}: not a checkpoint (no {MANIFEST}) nor a run's checkpoint folder (no {LATEST}: \
             {e}); give <out>/checkpoints/<variant>_seed<seed>[/task_<m>]",
            given.display()
        )
    })?;
    Ok(given.join(name.trim()))
}

impl DeployedCheckpoint {
    /// Loads the checkpoint at `given` (see [`checkpoint_folder`]) with the run's
    /// configuration (`config`, default `<out>/config.toml` three folders up). Errors name
    /// the file: a missing or unreadable manifest or configuration, a checkpoint taken inside
    /// a task, a policy that reads cameras (a deployment carries joint state only).
    pub fn load(given: &Path, config: Option<&Path>) -> anyhow::Result<Self> {
        let dir = checkpoint_folder(given)?;
        let manifest_path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&manifest_path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", manifest_path.display()))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a checkpoint manifest: {e}",
                manifest_path.display()
            )
        })?;
        if manifest.in_task.is_some() {
            anyhow::bail!(
                "{}: a checkpoint inside a task (field `in_task`); deploy a task checkpoint \
                 (task_<m>), or finish the run with `stellar run --resume`",
                manifest_path.display()
            );
        }
        let config_path = match config {
            Some(p) => p.to_path_buf(),
            None => dir
                .ancestors()
                .nth(3)
                .map(|out| out.join(crate::run::CONFIG_FILE))
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: cannot find the run's {} above it; give --config",
                        dir.display(),
                        crate::run::CONFIG_FILE
                    )
                })?,
        };
        let config = StellarConfig::from_file(&config_path)?;
        if config.variant.slug() != manifest.run.variant || config.seed != manifest.run.seed {
            anyhow::bail!(
                "{}: variant {} seed {}, but {} is of variant {} seed {}",
                config_path.display(),
                config.variant.slug(),
                config.seed,
                manifest_path.display(),
                manifest.run.variant,
                manifest.run.seed
            );
        }
        if config.train.torch_threads > 0 {
            tch::set_num_threads(config.train.torch_threads as i32);
        }
        let parts = load_parts(&dir, config.device)?;
        let policy_cfg = parts.policy.config().clone();
        if !policy_cfg.data.cameras.is_empty() {
            anyhow::bail!(
                "{}: the policy reads cameras ({}); a deployment carries joint state only \
                 (train on a state-only dataset)",
                dir.display(),
                policy_cfg
                    .data
                    .cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let text = MiniLm::from_dir(&stellar_policy::text::minilm_model_dir()?, tch::Device::Cpu)?;
        let mut model = PolicyModel::new(policy_cfg.clone(), text)?;
        model.replace_policy(parts.policy)?;
        let mut index = None;
        if let (Some(kind), Some(memo)) = (space_kind(policy_cfg.variant), parts.knowledge) {
            let d = policy_cfg.network.vae.latent_dim as usize;
            let mut space = KnowledgeSpace::new(knowledge_config(&config), d, kind)?
                .with_slots(policy_cfg.network.knowledge.max_components as usize);
            space.restore(memo, parts.skills)?;
            install_restored(&mut model, &space)?;
            index = space
                .memo()
                .snapshot()
                .map(|s| KnowledgeIndex::new(&s))
                .transpose()?;
        }
        Ok(Self {
            dir,
            manifest,
            config,
            model,
            index,
        })
    }

    /// Action width of the policy.
    pub fn action_dim(&self) -> usize {
        self.model.policy().config().data.action_dim as usize
    }

    /// State width the policy reads.
    pub fn state_dim(&self) -> usize {
        self.model.policy().config().data.proprio_dim as usize
    }

    /// The evaluation row of R this checkpoint's run measured after its last task (one cell
    /// per task learned so far).
    pub fn last_row(&self) -> Option<&[f64]> {
        self.manifest.rows.last().map(Vec::as_slice)
    }
}

/// The loaded policy acting on `task` as the robot loop's [`ChunkSource`]: each episode
/// re-seeded by its seed (as evaluation rollouts are), in evaluation mode from
/// [`PolicyChunks::new`] until dropped.
pub struct PolicyChunks<'a> {
    checkpoint: &'a mut DeployedCheckpoint,
    task: Task,
    component: Option<usize>,
}

impl<'a> PolicyChunks<'a> {
    /// The policy of `checkpoint` on `task` (prepared for evaluation, as a run's
    /// evaluation prepares it for each task).
    pub fn new(checkpoint: &'a mut DeployedCheckpoint, task: Task) -> anyhow::Result<Self> {
        checkpoint
            .model
            .prepare(&task)
            .map_err(|m| anyhow::anyhow!("preparing the policy for `{}`: {m}", task.instruction))?;
        Ok(Self {
            checkpoint,
            task,
            component: None,
        })
    }

    /// The knowledge component of largest responsibility for the latent of `state` (its
    /// posterior mean: nothing is drawn from torch's generator).
    fn component_of(&mut self, state: &[f32]) -> anyhow::Result<Option<usize>> {
        let Some(index) = &self.checkpoint.index else {
            return Ok(None);
        };
        let sample = ChunkSample {
            task: Arc::new(self.task.clone()),
            episode: 0,
            frame: 0,
            state: state.to_vec(),
            images: Default::default(),
            actions: Vec::new(),
            action_dim: 1,
            valid: 0,
        };
        let z = self.checkpoint.model.encode_latents(&[&sample], 0, false)?;
        let row: Vec<f64> = z.row(0).to_vec();
        let mut p = vec![0.0; index.k()];
        index.responsibilities_into(&row, &mut p)?;
        Ok(p.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, _)| k))
    }
}

impl Drop for PolicyChunks<'_> {
    fn drop(&mut self) {
        // Back to the training state, as a run's evaluation leaves it; nothing to report.
        let _ = self.checkpoint.model.finish();
    }
}

impl ChunkSource for PolicyChunks<'_> {
    fn reset(&mut self, seed: u64) -> Result<(), String> {
        ChunkPolicy::reset(&mut self.checkpoint.model, seed);
        Ok(())
    }

    fn next_chunk(&mut self, observation: &RobotObservation) -> Result<Vec<Vec<f32>>, String> {
        let obs = Observation {
            state: observation.state.clone(),
            images: Default::default(),
        };
        let chunk = ChunkPolicy::act(&mut self.checkpoint.model, &self.task, &obs)?;
        self.component = self
            .component_of(&observation.state)
            .map_err(|e| format!("{e:#}"))?;
        Ok(chunk)
    }

    fn knowledge_component(&self) -> Option<usize> {
        self.component
    }
}
