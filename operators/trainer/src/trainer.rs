//! Algorithm 2 of the paper, one task at a time.

use std::time::{Duration, Instant};

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Environment, Observation as EnvObservation, Task};
use stellar_eval::{ChunkPolicy, success_rate};
use stellar_knowledge::{KnowledgeSnapshot, MemoVb};
use stellar_policy::{
    CachedTextEncoder, KnowledgeSnapshotTensors, LossDict, Policy, PolicyConfig, StellarPolicy,
    TextEncoder, Variant,
};
use stellar_replay::{BatchMixer, ChunkSample, KnowledgeBuffer, ReplayBuffer};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Tensor};

use crate::batch::{observation, training_batch};
use crate::error::{Error, Result};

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
    /// Wall time of the optimisation steps.
    pub train_time: Duration,
    /// Wall time of the knowledge updates (part of `train_time`).
    pub knowledge_time: Duration,
    /// Replay samples after the task.
    pub replay_len: usize,
}

/// A Stellar policy learning tasks one after another.
pub struct ContinualTrainer<E: TextEncoder> {
    policy: StellarPolicy,
    opt: nn::Optimizer,
    text: CachedTextEncoder<E>,
    knowledge: Option<MemoVb>,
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
        if variant == Variant::TsStellar {
            return Err(Error::Data(
                "TS-Stellar's HDP knowledge updates are not wired into the trainer yet; use t_stellar".into(),
            ));
        }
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
        let mut opt = nn::AdamW::default().build(policy.var_store(), cfg.lr)?;
        opt.set_weight_decay(cfg.weight_decay);
        let knowledge = match variant {
            Variant::TStellar | Variant::WoVae => Some(MemoVb::new(knowledge_cfg, latent_dim)?),
            _ => None,
        };
        Ok(Self {
            policy,
            opt,
            text: CachedTextEncoder::new(text),
            knowledge,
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
        let mut rows: Vec<f64> = Vec::with_capacity(items.len() * 10);
        let mut d = 0;
        for part in items.chunks(256) {
            let obs = observation(part, &self.cameras, &mut self.text, self.device)?;
            let levels = self.policy.latents(&obs, true)?;
            let z = levels
                .first()
                .ok_or_else(|| Error::Data("this variant has no latent".into()))?
                .to_device(Device::Cpu)
                .to_kind(tch::Kind::Double)
                .contiguous();
            d = z.size()[1] as usize;
            let values: Vec<f64> = Vec::<f64>::try_from(z.view([-1]))?;
            rows.extend(values);
        }
        let n = rows.len() / d.max(1);
        let x = Array2::from_shape_vec((n, d), rows.clone())
            .map_err(|e| Error::Data(format!("latents: {e}")))?;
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
        let means: Vec<f64> = snapshot.means.iter().flatten().copied().collect();
        let variances: Vec<f64> = snapshot.variances.iter().flatten().copied().collect();
        let prior = KnowledgeSnapshotTensors::new(
            &snapshot.weights,
            &means,
            &variances,
            d as i64,
            self.device,
        )?;
        self.policy.set_task_prior(Box::new(prior))?;
        Ok(KnowledgeUpdate {
            task: task.index,
            step,
            snapshot,
            latents: rows,
            took: started.elapsed(),
        })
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
            let mut actor = Actor { trainer: self };
            let (rate, _) = success_rate(env, &mut actor, task, episodes, max_steps)?;
            rates.push(rate);
        }
        self.policy.set_training(true);
        Ok(rates)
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
