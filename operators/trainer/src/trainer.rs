//! Algorithm 2 of the paper run sequentially, one task at a time, from the same pieces the
//! dataflow's stages use ([`TaskPlan`] from `replay`, [`TaskTraining`] from `train`,
//! [`PolicyModel`] from `latent` and `evaluate`, [`KnowledgeSpace`] with the exact snapshot
//! from `knowledge`): the reference the dataflow is checked against, and a library entry
//! point for experiments that need no graph (examples, probes).

use std::sync::Arc;

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Environment, Task, round_seed, task_seed};
use stellar_eval::{ChunkPolicy, RolloutSpec, success_rate};
use stellar_knowledge::{KnowledgeSpace, MemoVb, SkillKnowledge, SkillState, SpaceKind};
use stellar_memovb::{KnowledgeUpdate, exact_snapshot};
use stellar_policy::{PolicyConfig, RoutingSensitivity, StellarPolicy, TextEncoder, Variant};
use stellar_replay::{ChunkSample, ReplayBuffer, TaskPlan};

use crate::error::{Error, Result};
use crate::model::{Inspection, PolicyModel};
use crate::train::{StepLog, TaskLog, TaskTraining, TrainerConfig};

/// Whether a variant has a knowledge space, and which levels.
pub fn space_kind(variant: Variant) -> Option<SpaceKind> {
    match variant {
        Variant::TStellar | Variant::WoVae => Some(SpaceKind::Tasks),
        Variant::TsStellar => Some(SpaceKind::TasksAndSkills),
        Variant::Er | Variant::WoKs => None,
    }
}

/// A Stellar policy learning tasks one after another, without a dataflow.
pub struct ContinualTrainer<E: TextEncoder> {
    model: PolicyModel<E>,
    knowledge: Option<KnowledgeSpace>,
    replay: ReplayBuffer,
    cfg: TrainerConfig,
    /// Tasks learned so far (the next task's stage).
    learned: usize,
}

impl<E: TextEncoder> std::fmt::Debug for ContinualTrainer<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ContinualTrainer")
            .field("model", &self.model)
            .field("cfg", &self.cfg)
            .field("replay", &self.replay.len())
            .finish_non_exhaustive()
    }
}

impl<E: TextEncoder> ContinualTrainer<E> {
    /// Builds the policy of `policy_cfg` (torch seeded with the run's seed first) and, for
    /// the variants that have one, an empty knowledge space of `knowledge_cfg`.
    pub fn new(
        policy_cfg: PolicyConfig,
        knowledge_cfg: stellar_knowledge::KnowledgeConfig,
        text: E,
        cfg: TrainerConfig,
    ) -> Result<Self> {
        let kind = space_kind(policy_cfg.variant);
        cfg.schedule.validate(kind.is_some())?;
        let latent_dim = policy_cfg.vae.latent_dim as usize;
        tch::manual_seed(cfg.seed as i64);
        let model = PolicyModel::new(policy_cfg, text)?;
        let knowledge = kind
            .map(|k| KnowledgeSpace::new(knowledge_cfg, latent_dim, k))
            .transpose()?
            .map(|s| s.with_slots(model.max_components()));
        Ok(Self {
            model,
            knowledge,
            replay: ReplayBuffer::new(cfg.replay_fraction)?,
            cfg,
            learned: 0,
        })
    }

    /// The policy.
    pub fn policy(&self) -> &StellarPolicy {
        self.model.policy()
    }

    /// The knowledge space's task-level memoVB, if this variant has one.
    pub fn knowledge(&self) -> Option<&MemoVb> {
        self.knowledge.as_ref().map(KnowledgeSpace::memo)
    }

    /// TS-Stellar's skill-level HDP (None for the other variants).
    pub fn skills(&self) -> Option<&SkillKnowledge> {
        self.knowledge.as_ref().and_then(KnowledgeSpace::skills)
    }

    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Optimisation steps per task.
    pub fn steps_per_task(&self) -> usize {
        self.cfg.schedule.steps_per_task
    }

    /// TS-Stellar: installs task `task`'s skill mixture as the skill prior.
    pub fn use_skill_prior_of(&mut self, task: usize) -> Result<()> {
        self.model.use_skill_prior_of(task)
    }

    /// Learns `task` from its samples mixed with the replay buffer; updates the knowledge
    /// space every `n_dp` steps while below `n_max`; stores the task's replay share.
    pub fn learn_task(
        &mut self,
        task: &Task,
        samples: &[ChunkSample],
        on_step: &mut dyn FnMut(StepLog),
    ) -> Result<TaskLog> {
        let mut rng = StdRng::seed_from_u64(task_seed(self.cfg.seed, task.index));
        let plan = TaskPlan::draw(
            Arc::new(task.clone()),
            samples.to_vec(),
            &mut self.replay,
            &self.cfg.schedule,
            self.knowledge.is_some(),
            &mut rng,
        )?;
        let mut training =
            TaskTraining::start(&mut self.model, &self.cfg, plan.own_samples(), self.learned)?;
        self.learned += 1;
        let mut update = 0;
        for step in 0..self.cfg.schedule.steps_per_task {
            let loss = training.step(&mut self.model, task.index, step, &plan.batch(step))?;
            if let Some(space) = self.knowledge.as_mut()
                && self.cfg.schedule.is_update(step)
            {
                let started = std::time::Instant::now();
                let (_, items) = plan
                    .update(update)
                    .ok_or_else(|| Error::Data(format!("the plan has no update {update}")))?;
                update += 1;
                let (z_task, z_skill) =
                    self.model.round_latents(&items, space.skills().is_some())?;
                let round = space.update(
                    task.index,
                    round_seed(self.cfg.seed, task.index, update - 1),
                    z_task.view(),
                    z_skill,
                )?;
                let snapshot = exact_snapshot(space.memo())?.ok_or_else(|| {
                    Error::Data("the knowledge space has no components after an update".into())
                })?;
                let skills = space.skills().cloned().map(Arc::new);
                self.model
                    .install_knowledge(&snapshot, skills.clone(), task.index)?;
                let state = Arc::new((
                    space.memo().to_state(),
                    space.skills().map(SkillKnowledge::state),
                ));
                let skill_prior = self.model.training_skill_prior()?;
                training.record(
                    KnowledgeUpdate {
                        task: task.index,
                        round: update - 1,
                        step,
                        snapshot,
                        skills,
                        latents: Arc::new(z_task),
                        took: started.elapsed(),
                        state,
                        batches: round.batches,
                    },
                    skill_prior,
                );
            }
            on_step(StepLog {
                task: task.index,
                step,
                loss,
                components: self.knowledge.as_ref().map(|k| k.memo().k()),
            });
        }
        Ok(training.finish(self.replay.len()))
    }

    /// Installs state saved at a task boundary (a checkpoint): the policy's parameters, the
    /// knowledge space (its exact snapshot becomes the policy's prior again), TS-Stellar's
    /// skill space (its training task's mixture becomes the skill prior again) and the replay
    /// buffer.
    pub fn restore_state(
        &mut self,
        policy: StellarPolicy,
        knowledge: Option<MemoVb>,
        skills: Option<SkillState>,
        replay: ReplayBuffer,
    ) -> Result<()> {
        if replay.fraction() != self.cfg.replay_fraction {
            return Err(Error::Data(format!(
                "the checkpoint's replay buffer keeps {} of each task, this run {}",
                replay.fraction(),
                self.cfg.replay_fraction
            )));
        }
        self.model.replace_policy(policy)?;
        match (self.knowledge.as_mut(), knowledge) {
            (Some(space), Some(memo)) => {
                space.restore(memo, skills)?;
                install_restored(&mut self.model, space)?;
            }
            (None, None) => {}
            (Some(_), None) => {
                return Err(Error::Data(
                    "the checkpoint has no knowledge space; this variant needs one".into(),
                ));
            }
            (None, Some(_)) => {
                return Err(Error::Data(
                    "the checkpoint has a knowledge space; this variant has none".into(),
                ));
            }
        }
        self.replay = replay;
        Ok(())
    }

    /// The current VAE's latents of `samples` at latent level `level` (see
    /// [`PolicyModel::encode_latents`]).
    pub fn encode_latents(
        &mut self,
        samples: &[&ChunkSample],
        level: usize,
        sample: bool,
    ) -> Result<Array2<f64>> {
        self.model.encode_latents(samples, level, sample)
    }

    /// Success rate on each task (closed loop), `episodes` rollouts of at most `max_steps`.
    pub fn evaluate(
        &mut self,
        env: &mut dyn Environment,
        tasks: &[Task],
        episodes: usize,
        max_steps: usize,
    ) -> Result<Vec<f64>> {
        let mut rates = Vec::with_capacity(tasks.len());
        for task in tasks {
            self.model.prepare(task).map_err(Error::Data)?;
            let rate = success_rate(
                env,
                &mut self.model,
                task,
                episodes,
                RolloutSpec::whole_chunks(max_steps),
            );
            self.model.finish().map_err(Error::Data)?;
            rates.push(rate?.0);
        }
        Ok(rates)
    }

    /// The policy on a few samples for inspection (see [`PolicyModel::inspect`]).
    pub fn inspect(&mut self, samples: &[&ChunkSample], seed: u64) -> Result<Inspection> {
        self.model.inspect(samples, seed)
    }

    /// Each sample's expert activations (see [`PolicyModel::expert_activations`]).
    pub fn expert_activations(&mut self, samples: &[&ChunkSample]) -> Result<Vec<Vec<f64>>> {
        self.model.expert_activations(samples)
    }

    /// How much the routers listen to e_know versus e_lang (see
    /// [`PolicyModel::routing_sensitivity`]).
    pub fn routing_sensitivity(
        &mut self,
        a: &[&ChunkSample],
        b: &[&ChunkSample],
    ) -> Result<Option<RoutingSensitivity>> {
        self.model.routing_sensitivity(a, b)
    }
}

/// After a restore: the space's exact snapshot as the task prior and, for TS-Stellar, the
/// training task's skill mixture as the skill prior (what the last update installed).
pub fn install_restored<E: TextEncoder>(
    model: &mut PolicyModel<E>,
    space: &KnowledgeSpace,
) -> Result<()> {
    let Some(snapshot) = exact_snapshot(space.memo())? else {
        return Ok(());
    };
    let skills = space.skills().cloned().map(Arc::new);
    let task = space.skills().and_then(SkillKnowledge::training_task);
    match (skills, task) {
        (Some(s), Some(t)) => model.install_knowledge(&snapshot, Some(s), t),
        _ => model.install_knowledge(&snapshot, None, 0),
    }
}
