//! Algorithm 2 of the paper, one task at a time.

use std::time::{Duration, Instant};

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Environment, Observation as EnvObservation, Task};
use stellar_eval::{ChunkPolicy, success_rate};
use stellar_knowledge::{KnowledgeSnapshot, MemoVb};
use stellar_policy::{
    CachedTextEncoder, LossDict, Policy, PolicyConfig, RoutingSensitivity, StellarPolicy,
    TextEncoder, Variant,
};
use stellar_replay::{BatchMixer, ChunkSample, KnowledgeBuffer, ReplayBuffer};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Tensor};

use crate::batch::{observation, training_batch};
use crate::error::{Error, Result};
use crate::skills::{SkillKnowledge, SkillState, prior_tensors};

/// The trainer's schedule (paper Algorithm 2 and its hyperparameter table).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainerConfig {
    /// Optimisation steps per task.
    pub steps_per_task: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm clip (0 disables it).
    pub grad_clip: f64,
    /// Update the knowledge space every `n_dp` steps ...
    pub n_dp: usize,
    /// ... while the step is below `n_max`.
    pub n_max: usize,
    /// Items of the knowledge buffer encoded per update.
    pub k_know: usize,
    /// Fraction of each finished task kept for replay.
    pub replay_fraction: f64,
    /// Seed of sampling (batches, replay, knowledge buffer).
    pub seed: u64,
}

/// One optimisation step, for logs and progress bars.
#[derive(Debug, Clone, Copy)]
pub struct StepLog {
    /// Task index.
    pub task: usize,
    /// Step within the task (0-based).
    pub step: usize,
    /// Loss terms.
    pub loss: LossDict,
    /// Knowledge components after this step (None without a knowledge space).
    pub components: Option<usize>,
}

/// One knowledge-space update.
#[derive(Debug, Clone)]
pub struct KnowledgeUpdate {
    /// Task index.
    pub task: usize,
    /// Step at which it ran.
    pub step: usize,
    /// The snapshot it produced.
    pub snapshot: KnowledgeSnapshot,
    /// The latents it was fitted to (row-major `n x D`).
    pub latents: Vec<f64>,
    /// How long it took (encoding + memoVB).
    pub took: Duration,
}

/// What learning one task did.
#[derive(Debug, Clone, Default)]
pub struct TaskLog {
    /// Steps run.
    pub steps: usize,
    /// Mean loss terms over the last tenth of the steps.
    pub final_loss: LossDict,
    /// The knowledge-space updates, in order.
    pub knowledge: Vec<KnowledgeUpdate>,
    /// TS-Stellar: the skill mixture each knowledge update installed as the skill prior (the
    /// task's HDP group), in the order of `knowledge`; empty for the other variants.
    pub skill_priors: Vec<KnowledgeSnapshot>,
    /// Wall time of the optimisation steps.
    pub train_time: Duration,
    /// Wall time of the knowledge updates (part of `train_time`).
    pub knowledge_time: Duration,
    /// Replay samples after the task.
    pub replay_len: usize,
}

/// What [`ContinualTrainer::inspect`] saw on a few samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// Mean router probability of each expert.
    pub expert_usage: Vec<f64>,
    /// One predicted chunk per sample: `chunk` rows of `A` actions.
    pub predicted: Vec<Vec<Vec<f32>>>,
    /// Each sample's demonstrated chunk (its valid steps only), rows of `A`.
    pub demonstrated: Vec<Vec<Vec<f32>>>,
}

/// A Stellar policy learning tasks one after another.
pub struct ContinualTrainer<E: TextEncoder> {
    policy: StellarPolicy,
    opt: nn::Optimizer,
    text: CachedTextEncoder<E>,
    knowledge: Option<MemoVb>,
    skills: Option<SkillKnowledge>,
    replay: ReplayBuffer,
    rng: StdRng,
    cfg: TrainerConfig,
    cameras: Vec<String>,
    device: Device,
}

impl<E: TextEncoder> std::fmt::Debug for ContinualTrainer<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ContinualTrainer")
            .field("variant", &self.policy.config().variant)
            .field("cfg", &self.cfg)
            .field("replay", &self.replay.len())
            .finish_non_exhaustive()
    }
}

impl<E: TextEncoder> ContinualTrainer<E> {
    /// Builds the policy of `policy_cfg` and, for the variants that have one (T-Stellar,
    /// w/o VAE), an empty knowledge space of `knowledge_cfg`.
    pub fn new(
        policy_cfg: PolicyConfig,
        knowledge_cfg: stellar_knowledge::KnowledgeConfig,
        text: E,
        cfg: TrainerConfig,
    ) -> Result<Self> {
        if cfg.batch_size == 0 || cfg.n_dp == 0 {
            return Err(Error::Data("batch_size and n_dp must be at least 1".into()));
        }
        let variant = policy_cfg.variant;
        // Initialisation, noise levels and sampling all draw from torch's generator.
        tch::manual_seed(cfg.seed as i64);
        let cameras = policy_cfg
            .data
            .cameras
            .iter()
            .map(|c| c.name.clone())
            .collect();
        let latent_dim = policy_cfg.vae.latent_dim as usize;
        let policy = StellarPolicy::new(policy_cfg)?;
        let device = policy.device();
        let opt = build_optimizer(&policy, &cfg)?;
        // TS-Stellar keeps T-Stellar's task-level DP and adds the skill-level HDP.
        let skills = match variant {
            Variant::TsStellar => Some(SkillKnowledge::new(knowledge_cfg.clone())?),
            _ => None,
        };
        let knowledge = match variant {
            Variant::TStellar | Variant::WoVae | Variant::TsStellar => {
                let dp = stellar_knowledge::KnowledgeConfig {
                    model: stellar_knowledge::ModelKind::Dpmm,
                    ..knowledge_cfg
                };
                Some(MemoVb::new(dp, latent_dim)?)
            }
            _ => None,
        };
        Ok(Self {
            policy,
            opt,
            text: CachedTextEncoder::new(text),
            knowledge,
            skills,
            replay: ReplayBuffer::new(cfg.replay_fraction)?,
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            cameras,
            device,
        })
    }

    /// The policy.
    pub fn policy(&self) -> &StellarPolicy {
        &self.policy
    }

    /// The knowledge space, if this variant has one.
    pub fn knowledge(&self) -> Option<&MemoVb> {
        self.knowledge.as_ref()
    }

    /// TS-Stellar's skill-level HDP (None for the other variants).
    pub fn skills(&self) -> Option<&SkillKnowledge> {
        self.skills.as_ref()
    }

    /// TS-Stellar: installs task `task`'s skill mixture (its HDP group's weights over the
    /// shared skills; the top-level mixture for a task without a group) as the skill prior.
    /// Does nothing for the other variants or before the first knowledge update.
    pub fn use_skill_prior_of(&mut self, task: usize) -> Result<()> {
        let Some(snapshot) = self
            .skills
            .as_ref()
            .map(|s| s.snapshot_for(task))
            .transpose()?
            .flatten()
        else {
            return Ok(());
        };
        self.policy.set_skill_prior(Box::new(prior_tensors(
            &snapshot,
            self.max_components(),
            self.device,
        )?))?;
        Ok(())
    }

    /// Optimisation steps per task.
    pub fn steps_per_task(&self) -> usize {
        self.cfg.steps_per_task
    }

    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Learns `task` from its samples mixed with the replay buffer; updates the knowledge
    /// space every `n_dp` steps while below `n_max`; stores the task's replay share.
    pub fn learn_task(
        &mut self,
        task: &Task,
        samples: &[ChunkSample],
        on_step: &mut dyn FnMut(StepLog),
    ) -> Result<TaskLog> {
        self.start_task(task.index)?;
        // The replay buffer is moved out while batches borrow it and put back whatever happens,
        // so a failed task never loses what earlier tasks stored.
        let replay = std::mem::take(&mut self.replay);
        let result = self.train_steps(task, samples, &replay, on_step);
        self.replay = replay;
        let mut log = result?;
        self.replay.add_task(task.index, samples, &mut self.rng);
        log.replay_len = self.replay.len();
        Ok(log)
    }

    /// Every task starts from state a checkpoint holds, so a resumed run continues exactly:
    /// torch's generator, the sampling RNG and memoVB's move RNG are re-seeded from
    /// (seed, task), and AdamW starts afresh (tch cannot save its moments).
    fn start_task(&mut self, task: usize) -> Result<()> {
        let seed = task_seed(self.cfg.seed, task);
        tch::manual_seed(seed as i64);
        self.rng = StdRng::seed_from_u64(seed);
        if let Some(ks) = self.knowledge.as_mut() {
            ks.reseed(seed.rotate_left(32));
        }
        self.opt = build_optimizer(&self.policy, &self.cfg)?;
        Ok(())
    }

    /// Installs state saved at a task boundary (a checkpoint): the policy's parameters, the
    /// knowledge space (its snapshot becomes the policy's prior again), TS-Stellar's skill
    /// space (its training task's mixture becomes the skill prior again) and the replay buffer.
    /// The next [`ContinualTrainer::learn_task`] then runs exactly as it would have without
    /// the interruption.
    pub fn restore_state(
        &mut self,
        policy: StellarPolicy,
        knowledge: Option<MemoVb>,
        skills: Option<SkillState>,
        replay: ReplayBuffer,
    ) -> Result<()> {
        if skills.is_some() != self.skills.is_some() {
            return Err(Error::Data(format!(
                "the checkpoint {} a skill space, this variant {}",
                if skills.is_some() { "has" } else { "has no" },
                if self.skills.is_some() {
                    "(TS-Stellar) needs one"
                } else {
                    "has none"
                }
            )));
        }
        if policy.config() != self.policy.config() {
            return Err(Error::Data(
                "the checkpoint's policy configuration differs from this run's".into(),
            ));
        }
        if knowledge.is_some() != self.knowledge.is_some() {
            return Err(Error::Data(format!(
                "the checkpoint {} a knowledge space, this variant {}",
                if knowledge.is_some() { "has" } else { "has no" },
                if self.knowledge.is_some() {
                    "needs one"
                } else {
                    "has none"
                }
            )));
        }
        if replay.fraction() != self.cfg.replay_fraction {
            return Err(Error::Data(format!(
                "the checkpoint's replay buffer keeps {} of each task, this run {}",
                replay.fraction(),
                self.cfg.replay_fraction
            )));
        }
        self.policy = policy;
        self.policy.set_training(true);
        if let Some(snapshot) = knowledge.as_ref().and_then(MemoVb::snapshot) {
            self.policy.set_task_prior(Box::new(prior_tensors(
                &snapshot,
                self.max_components(),
                self.device,
            )?))?;
        }
        self.knowledge = knowledge;
        if let (Some(space), Some(state)) = (self.skills.as_mut(), skills) {
            space.restore(state)?;
            if let Some(t) = space.training_task() {
                self.use_skill_prior_of(t)?;
            }
        }
        self.replay = replay;
        self.opt = build_optimizer(&self.policy, &self.cfg)?;
        Ok(())
    }

    fn train_steps(
        &mut self,
        task: &Task,
        samples: &[ChunkSample],
        replay: &ReplayBuffer,
        on_step: &mut dyn FnMut(StepLog),
    ) -> Result<TaskLog> {
        let started = Instant::now();
        let mut log = TaskLog::default();
        // Algorithm 2: B_know is cleared at every task; it borrows this task's batches.
        let mut know_buffer = KnowledgeBuffer::new();
        let mixer = BatchMixer::new(samples, replay)?;
        let mut tail: Vec<LossDict> = Vec::new();
        let tail_from = self.cfg.steps_per_task - self.cfg.steps_per_task / 10 - 1;
        let mut task_batches: Vec<usize> = Vec::new();
        self.policy.set_training(true);
        for step in 0..self.cfg.steps_per_task {
            let drawn = mixer.batch(self.cfg.batch_size, &mut self.rng);
            let batch = training_batch(&drawn, &self.cameras, &mut self.text, self.device)?;
            let (loss, terms) = self.policy.forward(&batch)?;
            if !terms.total.is_finite() {
                return Err(Error::Diverged {
                    task: task.index,
                    step,
                    loss: terms.total,
                });
            }
            self.opt.zero_grad();
            loss.backward();
            if self.cfg.grad_clip > 0.0 {
                self.opt.clip_grad_norm(self.cfg.grad_clip);
            }
            self.opt.step();
            know_buffer.extend(&drawn);
            if self.knowledge.is_some() && step % self.cfg.n_dp == 0 && step < self.cfg.n_max {
                let update = self.update_knowledge(task, step, &know_buffer, &mut task_batches)?;
                log.knowledge_time += update.took;
                log.knowledge.push(update);
                if let Some(prior) = self
                    .skills
                    .as_ref()
                    .map(|s| s.snapshot_for(task.index))
                    .transpose()?
                    .flatten()
                {
                    log.skill_priors.push(prior);
                }
            }
            if step >= tail_from {
                tail.push(terms);
            }
            on_step(StepLog {
                task: task.index,
                step,
                loss: terms,
                components: self.knowledge.as_ref().map(MemoVb::k),
            });
        }
        log.steps = self.cfg.steps_per_task;
        log.final_loss = mean_loss(&tail);
        log.train_time = started.elapsed();
        Ok(log)
    }

    /// Encodes `k_know` items of the knowledge buffer with the current VAE and updates the
    /// knowledge space: the task's first update adds its latents as new memoVB batches (old
    /// tasks' batches and components persist); later updates of the same task replace those
    /// batches' points with the fresh latents (memoVB's `SS - SS_old[b] + SS_new[b]`).
    fn update_knowledge(
        &mut self,
        task: &Task,
        step: usize,
        buffer: &KnowledgeBuffer<'_>,
        task_batches: &mut Vec<usize>,
    ) -> Result<KnowledgeUpdate> {
        let started = Instant::now();
        let items = buffer.sample(self.cfg.k_know, &mut self.rng);
        let x = self.encode_latents(&items, 0, true)?;
        let rows: Vec<f64> = x.iter().copied().collect();
        let Some(ks) = self.knowledge.as_mut() else {
            return Err(Error::Data("no knowledge space".into()));
        };
        if task_batches.is_empty() {
            let before = ks.batches().len();
            ks.warm_start(x.view())?;
            task_batches.extend(before..ks.batches().len());
        } else {
            ks.replace_batches(task_batches, x.view())?;
        }
        let snapshot = ks.snapshot().ok_or_else(|| {
            Error::Data("the knowledge space has no components after an update".into())
        })?;
        let prior = prior_tensors(&snapshot, self.max_components(), self.device)?;
        self.policy.set_task_prior(Box::new(prior))?;
        // TS-Stellar: refit the skill HDP with this task's fresh skill latents as its group
        // and take the skill KL against this task's mixture.
        if self.skills.is_some() {
            let z_skill = self.encode_latents(&items, 1, true)?;
            if let Some(skills) = self.skills.as_mut() {
                skills.update(task.index, z_skill)?;
            }
            self.use_skill_prior_of(task.index)?;
        }
        Ok(KnowledgeUpdate {
            task: task.index,
            step,
            snapshot,
            latents: rows,
            took: started.elapsed(),
        })
    }

    /// The policy's knowledge-component slots (priors keep the heaviest this many).
    fn max_components(&self) -> usize {
        self.policy.config().knowledge.max_components as usize
    }

    /// The current VAE's latents of `samples` at latent level `level` (0 = task, 1 = skill):
    /// posterior samples when `sample`, posterior means otherwise; `n x D`, on the CPU.
    pub fn encode_latents(
        &mut self,
        samples: &[&ChunkSample],
        level: usize,
        sample: bool,
    ) -> Result<Array2<f64>> {
        let mut rows: Vec<f64> = Vec::with_capacity(samples.len() * 10);
        let mut d = 0;
        for part in samples.chunks(256) {
            let obs = observation(part, &self.cameras, &mut self.text, self.device)?;
            let levels = self.policy.latents(&obs, sample)?;
            let z = levels
                .get(level)
                .ok_or_else(|| Error::Data(format!("this variant has no latent level {level}")))?
                .to_device(Device::Cpu)
                .to_kind(tch::Kind::Double)
                .contiguous();
            d = z.size()[1] as usize;
            let values: Vec<f64> = Vec::<f64>::try_from(z.view([-1]))?;
            rows.extend(values);
        }
        let n = rows.len() / d.max(1);
        Array2::from_shape_vec((n, d), rows).map_err(|e| Error::Data(format!("latents: {e}")))
    }

    /// Success rate on each task (closed loop), `episodes` rollouts of at most `max_steps`.
    pub fn evaluate(
        &mut self,
        env: &mut dyn Environment,
        tasks: &[Task],
        episodes: usize,
        max_steps: usize,
    ) -> Result<Vec<f64>> {
        self.policy.set_training(false);
        let mut rates = Vec::with_capacity(tasks.len());
        for task in tasks {
            // TS-Stellar rolls each task out under its own skill mixture (the instruction
            // names the task), then training resumes under the trained task's.
            self.use_skill_prior_of(task.index)?;
            let mut actor = Actor { trainer: self };
            let (rate, _) = success_rate(env, &mut actor, task, episodes, max_steps)?;
            rates.push(rate);
        }
        if let Some(t) = self.skills.as_ref().and_then(SkillKnowledge::training_task) {
            self.use_skill_prior_of(t)?;
        }
        self.policy.set_training(true);
        Ok(rates)
    }

    /// The policy on a few `samples` for inspection (Rerun), in evaluation mode: the mean
    /// routing weight per expert and a predicted chunk per sample beside its demonstration.
    /// The sampling noise comes from a generator seeded by `seed`, not torch's, so inspecting
    /// changes nothing that training or evaluation draws.
    pub fn inspect(&mut self, samples: &[&ChunkSample], seed: u64) -> Result<Inspection> {
        if samples.is_empty() {
            return Err(Error::Data("inspect: no samples".into()));
        }
        let was_training = self.policy.is_training();
        self.policy.set_training(false);
        let result = self.inspect_eval(samples, seed);
        self.policy.set_training(was_training);
        result
    }

    fn inspect_eval(&mut self, samples: &[&ChunkSample], seed: u64) -> Result<Inspection> {
        let o = observation(samples, &self.cameras, &mut self.text, self.device)?;
        let expert_usage = self.policy.expert_usage(&o)?;
        let cfg = self.policy.config();
        let (chunk, a) = (cfg.chunk as usize, cfg.data.action_dim as usize);
        let mut rng = StdRng::seed_from_u64(seed);
        let noise: Vec<f32> = (0..samples.len() * chunk * a)
            .map(|_| standard_normal(&mut rng))
            .collect();
        let noise = Tensor::from_slice(&noise).view([samples.len() as i64, chunk as i64, a as i64]);
        let pred = self
            .policy
            .predict_action_chunk_from(&o, &noise)?
            .to_device(Device::Cpu)
            .to_kind(tch::Kind::Float)
            .contiguous();
        let flat: Vec<f32> = Vec::<f32>::try_from(pred.view([-1]))?;
        let rows = |v: &[f32], dim: usize| -> Vec<Vec<f32>> {
            v.chunks(dim.max(1)).map(<[f32]>::to_vec).collect()
        };
        let predicted = flat.chunks(chunk * a).map(|c| rows(c, a)).collect();
        let demonstrated = samples
            .iter()
            .map(|s| {
                let valid = s.valid.min(s.chunk()) * s.action_dim;
                rows(&s.actions[..valid], s.action_dim)
            })
            .collect();
        Ok(Inspection {
            expert_usage,
            predicted,
            demonstrated,
        })
    }

    /// How much the routers listen to e_know versus e_lang, on paired samples `a` and `b` (the
    /// same number; typically of two tasks): see [`StellarPolicy::routing_sensitivity`]. None
    /// for ER.
    pub fn routing_sensitivity(
        &mut self,
        a: &[&ChunkSample],
        b: &[&ChunkSample],
    ) -> Result<Option<RoutingSensitivity>> {
        if a.is_empty() || a.len() != b.len() {
            return Err(Error::Data(format!(
                "routing_sensitivity: {} and {} samples; give the same number, at least one",
                a.len(),
                b.len()
            )));
        }
        let oa = observation(a, &self.cameras, &mut self.text, self.device)?;
        let ob = observation(b, &self.cameras, &mut self.text, self.device)?;
        Ok(self.policy.routing_sensitivity(&oa, &ob)?)
    }

    /// One action chunk for an environment observation of `task`.
    pub fn act(&mut self, task: &Task, obs: &EnvObservation) -> Result<Vec<Vec<f32>>> {
        let sample = ChunkSample {
            task: std::sync::Arc::new(task.clone()),
            episode: 0,
            frame: 0,
            state: obs.state.clone(),
            images: obs.images.clone(),
            actions: Vec::new(),
            action_dim: 1,
            valid: 0,
        };
        let o = observation(&[&sample], &self.cameras, &mut self.text, self.device)?;
        let chunk: Tensor = tch::no_grad(|| self.policy.predict_action_chunk(&o))?;
        let chunk = chunk
            .squeeze_dim(0)
            .to_device(Device::Cpu)
            .to_kind(tch::Kind::Float);
        let a = chunk.size()[1] as usize;
        let flat: Vec<f32> = Vec::<f32>::try_from(chunk.contiguous().view([-1]))?;
        Ok(flat.chunks(a).map(<[f32]>::to_vec).collect())
    }
}

struct Actor<'a, E: TextEncoder> {
    trainer: &'a mut ContinualTrainer<E>,
}

impl<E: TextEncoder> ChunkPolicy for Actor<'_, E> {
    fn act(
        &mut self,
        task: &Task,
        observation: &EnvObservation,
    ) -> std::result::Result<Vec<Vec<f32>>, String> {
        self.trainer
            .act(task, observation)
            .map_err(|e| e.to_string())
    }
}

/// AdamW over the policy's parameters with the configured rate and weight decay.
fn build_optimizer(policy: &StellarPolicy, cfg: &TrainerConfig) -> Result<nn::Optimizer> {
    let mut opt = nn::AdamW::default().build(policy.var_store(), cfg.lr)?;
    opt.set_weight_decay(cfg.weight_decay);
    Ok(opt)
}

/// The seed of task `task` in a run seeded `seed` (splitmix64 of both, so neighbouring seeds
/// and tasks get unrelated streams).
fn task_seed(seed: u64, task: usize) -> u64 {
    let mut z = seed
        .wrapping_add(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((task as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One N(0, 1) draw by Box-Muller (rand alone has no normal distribution).
fn standard_normal(rng: &mut StdRng) -> f32 {
    use rand::Rng;
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

fn mean_loss(terms: &[LossDict]) -> LossDict {
    let n = terms.len().max(1) as f64;
    let mut m = LossDict::default();
    for t in terms {
        m.total += t.total / n;
        m.sm += t.sm / n;
        m.bal += t.bal / n;
        m.recon_lang += t.recon_lang / n;
        m.recon_obs += t.recon_obs / n;
        m.kl += t.kl / n;
    }
    m
}
