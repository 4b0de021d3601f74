//! The learner's state as the graph starts: built fresh, or restored from a checkpoint, on the
//! worker that trains.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;

use stellar_knowledge::{KnowledgeConfig, KnowledgeSpace, SkillKnowledge, SpaceKind};
use stellar_policy::TextEncoder;
use stellar_replay::ReplayBuffer;
use stellar_trainer::{PolicyModel, TaskResume, install_restored};

use crate::checkpoint::{OPTIMIZER, load_parts};
use crate::dataflow::RunSpec;
use crate::sinks::KnowledgeState;

/// The learner's state on worker 0: the model (restored when a checkpoint is given), the
/// knowledge space and the replay buffer.
pub(crate) struct LearnerState<E: TextEncoder> {
    pub(crate) model: Rc<RefCell<PolicyModel<E>>>,
    pub(crate) space: Option<KnowledgeSpace>,
    pub(crate) replay: ReplayBuffer,
    pub(crate) components: Option<usize>,
    /// The task to pick up inside, when the checkpoint was taken inside one.
    pub(crate) resume: Option<TaskResume>,
}

pub(crate) fn learner_state<E: TextEncoder>(spec: &RunSpec<E>) -> anyhow::Result<LearnerState<E>> {
    let text = (spec.text)()?;
    // Initialisation draws from torch's generator: seeded by the run's seed.
    tch::manual_seed(spec.trainer.seed as i64);
    let mut model = PolicyModel::new(spec.policy.clone(), text)?;
    let latent_dim = spec.policy.vae.latent_dim as usize;
    let mut space = spec
        .space
        .map(|k| KnowledgeSpace::new(spec.knowledge.clone(), latent_dim, k))
        .transpose()?
        .map(|s| s.with_slots(spec.policy.knowledge.max_components as usize));
    let mut replay = ReplayBuffer::new(spec.trainer.replay_fraction)?;
    let mut resume = None;
    if let Some(restore) = &spec.restore {
        let dir = &restore.dir;
        let parts = load_parts(dir, spec.policy.device)?;
        model.replace_policy(parts.policy)?;
        let in_task = restore.manifest.in_task.as_ref();
        match (space.as_mut(), parts.knowledge) {
            (Some(space), Some(memo)) => {
                match in_task.and_then(|t| t.knowledge_batches.map(|b| (t.task_index, b))) {
                    Some((task, [from, to])) => {
                        space.restore_in_task(memo, parts.skills, task, from..to)?
                    }
                    None => space.restore(memo, parts.skills)?,
                }
                install_restored(&mut model, space)?;
            }
            // Inside the first task, before its first update: the space is still empty.
            (Some(_), None) if in_task.is_some_and(|t| t.knowledge_batches.is_none()) => {}
            (None, None) => {}
            (Some(_), None) => anyhow::bail!(
                "{}: the checkpoint has no knowledge space; this variant needs one",
                dir.display()
            ),
            (None, Some(_)) => anyhow::bail!(
                "{}: the checkpoint has a knowledge space; this variant has none",
                dir.display()
            ),
        }
        if parts.replay.fraction() != spec.trainer.replay_fraction {
            anyhow::bail!(
                "{}: the replay buffer keeps {} of each task, this run `replay.fraction` = {}",
                dir.display(),
                parts.replay.fraction(),
                spec.trainer.replay_fraction
            );
        }
        replay = parts.replay;
        if let Some(t) = in_task {
            let path = dir.join(OPTIMIZER);
            let optimizer = std::fs::read(&path)
                .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
            resume = Some(TaskResume {
                stage: t.stage,
                progress: t.progress.clone(),
                optimizer,
                optimizer_path: path,
            });
        }
    }
    let components = space.as_ref().map(|s| s.memo().k());
    Ok(LearnerState {
        model: Rc::new(RefCell::new(model)),
        space,
        replay,
        components,
        resume,
    })
}

/// The knowledge space's state as a checkpoint holds it.
pub(crate) fn knowledge_state(space: &KnowledgeSpace) -> KnowledgeState {
    Arc::new((
        space.memo().to_state(),
        space.skills().map(SkillKnowledge::state),
    ))
}

/// The knowledge stage of a worker that does not train: an empty space that never gets data
/// (its `memo_stats` shard still sums statistics).
pub(crate) fn empty_space<E>(spec: &RunSpec<E>) -> KnowledgeSpace {
    let d = spec.policy.vae.latent_dim.max(1) as usize;
    KnowledgeSpace::new(spec.knowledge.clone(), d, SpaceKind::Tasks)
        .or_else(|_| KnowledgeSpace::new(KnowledgeConfig::default(), d, SpaceKind::Tasks))
        .unwrap_or_else(|_| unreachable!("the default knowledge configuration is valid"))
}
