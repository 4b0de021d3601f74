//! The policy being learned, as every stage that uses it sees it: the networks, the cached
//! frozen text encoder, and the knowledge priors the latest knowledge update installed.
//!
//! The `train` stage owns it and lends it (an `Rc<RefCell<_>>`, on the one worker that
//! trains) to `latent` and `evaluate` with each request; it takes no optimisation step until
//! the reply is back, so a lent model is never changed under a reader.

use std::collections::BTreeMap;
use std::sync::Arc;

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Observation as EnvObservation, Task};
use stellar_eval::ChunkPolicy;
use stellar_knowledge::{KnowledgeSnapshot, SkillKnowledge};
use stellar_policy::{
    CachedTextEncoder, KnowledgeSnapshotTensors, PolicyConfig, RoutingSensitivity, StellarPolicy,
    TextEncoder,
};
use stellar_replay::ChunkSample;
use tch::{Device, Tensor};

use crate::batch::observation;
use crate::error::{Error, Result};

/// What [`PolicyModel::inspect`] saw on a few samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// Mean router probability of each expert.
    pub expert_usage: Vec<f64>,
    /// One predicted chunk per sample: `chunk` rows of `A` actions.
    pub predicted: Vec<Vec<Vec<f32>>>,
    /// Each sample's demonstrated chunk (its valid steps only), rows of `A`.
    pub demonstrated: Vec<Vec<Vec<f32>>>,
}

/// The policy networks with their text encoder and knowledge priors.
pub struct PolicyModel<E: TextEncoder> {
    policy: StellarPolicy,
    text: CachedTextEncoder<E>,
    cameras: Vec<String>,
    device: Device,
    /// TS-Stellar: the skill space of the latest update and the task it was trained for.
    skills: Option<(Arc<SkillKnowledge>, usize)>,
    /// TS-Stellar at evaluation: the skill latents of each rollout slot's episode so far, and
    /// the mixture last inferred from them (the skill prior in use).
    episode_skill: BTreeMap<usize, Vec<Vec<f64>>>,
    /// At evaluation: each rollout slot's noise stream, seeded by its episode's seed.
    episode_noise: BTreeMap<usize, StdRng>,
    eval_skill_prior: Option<KnowledgeSnapshot>,
}

impl<E: TextEncoder> std::fmt::Debug for PolicyModel<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyModel")
            .field("variant", &self.policy.config().variant)
            .field("cameras", &self.cameras)
            .finish_non_exhaustive()
    }
}

impl<E: TextEncoder> PolicyModel<E> {
    /// Builds the networks of `cfg` (initialised from torch's generator: seed it first).
    pub fn new(cfg: PolicyConfig, text: E) -> Result<Self> {
        let cameras = cfg.data.cameras.iter().map(|c| c.name.clone()).collect();
        let policy = StellarPolicy::new(cfg)?;
        let device = policy.device();
        Ok(Self {
            policy,
            text: CachedTextEncoder::new(text),
            cameras,
            device,
            skills: None,
            episode_skill: BTreeMap::new(),
            episode_noise: BTreeMap::new(),
            eval_skill_prior: None,
        })
    }

    /// The networks.
    pub fn policy(&self) -> &StellarPolicy {
        &self.policy
    }

    /// The networks, mutably (the optimiser's steps).
    pub fn policy_mut(&mut self) -> &mut StellarPolicy {
        &mut self.policy
    }

    /// The policy's knowledge-component slots (priors keep the heaviest this many).
    pub fn max_components(&self) -> usize {
        self.policy.config().knowledge.max_components as usize
    }

    /// The cameras the policy reads, in order.
    pub fn cameras(&self) -> &[String] {
        &self.cameras
    }

    /// The device the networks live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The text encoder (with its cache).
    pub fn text_mut(&mut self) -> &mut CachedTextEncoder<E> {
        &mut self.text
    }

    /// Replaces the networks (a checkpoint's); priors stay to be installed again.
    pub fn replace_policy(&mut self, policy: StellarPolicy) -> Result<()> {
        if policy.config() != self.policy.config() {
            return Err(Error::Data(
                "the checkpoint's policy configuration differs from this run's".into(),
            ));
        }
        self.policy = policy;
        self.policy.set_training(true);
        Ok(())
    }

    /// Installs a knowledge update: the task-level snapshot as the task prior and, for
    /// TS-Stellar, `task`'s skill mixture as the skill prior (training goes on under it).
    pub fn install_knowledge(
        &mut self,
        snapshot: &KnowledgeSnapshot,
        skills: Option<Arc<SkillKnowledge>>,
        task: usize,
    ) -> Result<()> {
        let prior = prior_tensors(snapshot, self.max_components(), self.device)?;
        self.policy.set_task_prior(Box::new(prior))?;
        if let Some(space) = skills {
            self.skills = Some((space, task));
            self.use_skill_prior_of(task)?;
        }
        Ok(())
    }

    /// TS-Stellar: installs task `task`'s skill mixture (its HDP group's weights over the
    /// shared skills; the top-level mixture for a task without a group) as the skill prior.
    /// Does nothing for the other variants or before the first knowledge update.
    pub fn use_skill_prior_of(&mut self, task: usize) -> Result<()> {
        let Some((space, _)) = &self.skills else {
            return Ok(());
        };
        let Some(snapshot) = space.snapshot_for(task)? else {
            return Ok(());
        };
        let prior = prior_tensors(&snapshot, self.max_components(), self.device)?;
        self.policy.set_skill_prior(Box::new(prior))?;
        Ok(())
    }

    /// TS-Stellar at evaluation, before acting on `obs`: encodes its skill latent (posterior
    /// mean), adds it to the episode's, and installs as the skill prior the HDP mixture
    /// inferred from them with the learned global sticks ([`SkillKnowledge::inferred_snapshot`]):
    /// the task index is not looked up. Does nothing for the other variants.
    pub fn infer_skill_prior(&mut self, task: &Task, obs: &EnvObservation) -> Result<()> {
        self.infer_skill_prior_in(0, task, obs)
    }

    /// [`Self::infer_skill_prior`] for the episode of rollout slot `slot`.
    pub fn infer_skill_prior_in(
        &mut self,
        slot: usize,
        task: &Task,
        obs: &EnvObservation,
    ) -> Result<()> {
        let Some((space, _)) = &self.skills else {
            return Ok(());
        };
        let space = Arc::clone(space);
        let sample = env_sample(task, obs);
        let z = self.encode_latents(&[&sample], 1, false)?;
        let episode = self.episode_skill.entry(slot).or_default();
        episode.extend(z.outer_iter().map(|r| r.to_vec()));
        let n = episode.len();
        let flat: Vec<f64> = episode.iter().flatten().copied().collect();
        let window = Array2::from_shape_vec((n, z.ncols()), flat)
            .map_err(|e| Error::Data(format!("episode skill latents: {e}")))?;
        let Some(snapshot) = space.inferred_snapshot(window.view())? else {
            return Ok(());
        };
        let prior = prior_tensors(&snapshot, self.max_components(), self.device)?;
        self.policy.set_skill_prior(Box::new(prior))?;
        self.eval_skill_prior = Some(snapshot);
        Ok(())
    }

    /// The skill mixture the last evaluation step inferred (TS-Stellar; None otherwise or
    /// before the first step of an evaluation).
    pub fn eval_skill_prior(&self) -> Option<&KnowledgeSnapshot> {
        self.eval_skill_prior.as_ref()
    }

    /// The skill mixture training runs under (TS-Stellar, after an update).
    pub fn training_skill_prior(&self) -> Result<Option<KnowledgeSnapshot>> {
        match &self.skills {
            Some((space, task)) => Ok(space.snapshot_for(*task)?),
            None => Ok(None),
        }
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

    /// A knowledge round's latents of `items`: task-level posterior samples and, when `skills`
    /// (TS-Stellar), skill-level ones, encoded in that order (each draws from torch's
    /// generator).
    pub fn round_latents(
        &mut self,
        items: &[&ChunkSample],
        skills: bool,
    ) -> Result<(Array2<f64>, Option<Array2<f64>>)> {
        let z_task = self.encode_latents(items, 0, true)?;
        let z_skill = if skills {
            Some(self.encode_latents(items, 1, true)?)
        } else {
            None
        };
        Ok((z_task, z_skill))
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

    /// Each sample's expert activations (every block's router probabilities, averaged over
    /// the sampling noise levels, blocks side by side), in evaluation mode.
    pub fn expert_activations(&mut self, samples: &[&ChunkSample]) -> Result<Vec<Vec<f64>>> {
        if samples.is_empty() {
            return Err(Error::Data("expert_activations: no samples".into()));
        }
        let was_training = self.policy.is_training();
        self.policy.set_training(false);
        let result = observation(samples, &self.cameras, &mut self.text, self.device)
            .and_then(|o| Ok(self.policy.expert_activations(&o)?));
        self.policy.set_training(was_training);
        let t = result?.to_kind(tch::Kind::Double).contiguous();
        let width = t.size().get(1).copied().unwrap_or(0).max(1) as usize;
        let flat: Vec<f64> = Vec::<f64>::try_from(t.view([-1]))?;
        Ok(flat.chunks(width).map(<[f64]>::to_vec).collect())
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

    /// Merges a task's own samples into the policy's normalisation statistics (their states
    /// and each sample's first action, so every demonstrated step counts once). Nothing when
    /// the policy does not normalise.
    pub fn observe_normalization(&mut self, own: &[ChunkSample]) -> Result<()> {
        if !self.policy.normalizes() || own.is_empty() {
            return Ok(());
        }
        let (p, a) = (own[0].state.len(), own[0].action_dim);
        let mut states = Vec::with_capacity(own.len() * p);
        let mut actions = Vec::with_capacity(own.len() * a);
        for s in own {
            if s.state.len() != p || s.action_dim != a || s.actions.len() < a {
                return Err(Error::Data(format!(
                    "episode {} frame {}: {} state values and {} actions of width {}, expected \
                     {p} and width {a}",
                    s.episode,
                    s.frame,
                    s.state.len(),
                    s.actions.len(),
                    s.action_dim
                )));
            }
            states.extend_from_slice(&s.state);
            actions.extend_from_slice(&s.actions[..a]);
        }
        let n = own.len() as i64;
        let states = Tensor::from_slice(&states).view([n, p as i64]);
        let actions = Tensor::from_slice(&actions).view([n, a as i64]);
        Ok(self.policy.observe_normalization(&states, &actions)?)
    }

    /// One action chunk for an environment observation of `task` (rollout slot 0).
    pub fn act(&mut self, task: &Task, obs: &EnvObservation) -> Result<Vec<Vec<f32>>> {
        let mut chunks = self.act_batch(task, &[0], &[obs])?;
        chunks
            .pop()
            .ok_or_else(|| Error::Data("the policy returned no chunk".into()))
    }

    /// One action chunk per environment observation of `task`, `observations[i]` that of
    /// rollout slot `slots[i]`, sampled in one batch; each sample's initial noise comes from its
    /// slot's stream (seeded by [`ChunkPolicy::reset_slot`]; a slot never reset starts from
    /// seed 0), so torch's generator is left alone.
    pub fn act_batch(
        &mut self,
        task: &Task,
        slots: &[usize],
        observations: &[&EnvObservation],
    ) -> Result<Vec<Vec<Vec<f32>>>> {
        let samples: Vec<ChunkSample> = observations.iter().map(|o| env_sample(task, o)).collect();
        let refs: Vec<&ChunkSample> = samples.iter().collect();
        let o = observation(&refs, &self.cameras, &mut self.text, self.device)?;
        let cfg = self.policy.config();
        let (chunk, a) = (cfg.chunk as usize, cfg.data.action_dim as usize);
        let mut noise = Vec::with_capacity(slots.len() * chunk * a);
        for &slot in slots {
            let rng = self
                .episode_noise
                .entry(slot)
                .or_insert_with(|| StdRng::seed_from_u64(0));
            noise.extend((0..chunk * a).map(|_| standard_normal(rng)));
        }
        let noise = Tensor::from_slice(&noise).view([slots.len() as i64, chunk as i64, a as i64]);
        let chunks = self
            .policy
            .predict_action_chunk_from(&o, &noise)?
            .to_device(Device::Cpu)
            .to_kind(tch::Kind::Float);
        let flat: Vec<f32> = Vec::<f32>::try_from(chunks.contiguous().view([-1]))?;
        Ok(flat
            .chunks(chunk * a)
            .map(|c| c.chunks(a).map(<[f32]>::to_vec).collect())
            .collect())
    }
}

/// Rollouts in evaluation mode; TS-Stellar's skill prior at every step is the mixture inferred
/// from the episode's skill latents so far ([`PolicyModel::infer_skill_prior`]), never looked
/// up by task index; afterwards training resumes under the trained task's mixture.
impl<E: TextEncoder> ChunkPolicy for PolicyModel<E> {
    fn prepare(&mut self, _task: &Task) -> std::result::Result<(), String> {
        self.policy.set_training(false);
        self.episode_skill.clear();
        self.eval_skill_prior = None;
        Ok(())
    }

    fn reset(&mut self, seed: u64) {
        self.reset_slot(0, seed);
    }

    /// Clears the slot's skill latents and seeds its noise stream from the episode's seed.
    fn reset_slot(&mut self, slot: usize, seed: u64) {
        self.episode_skill.remove(&slot);
        self.episode_noise.insert(slot, StdRng::seed_from_u64(seed));
    }

    fn finish(&mut self) -> std::result::Result<(), String> {
        let training = self.skills.as_ref().map(|(_, t)| *t);
        let restored = match training {
            Some(t) => self.use_skill_prior_of(t).map_err(|e| e.to_string()),
            None => Ok(()),
        };
        self.policy.set_training(true);
        restored
    }

    fn act(
        &mut self,
        task: &Task,
        observation: &EnvObservation,
    ) -> std::result::Result<Vec<Vec<f32>>, String> {
        self.infer_skill_prior(task, observation)
            .map_err(|e| e.to_string())?;
        PolicyModel::act(self, task, observation).map_err(|e| e.to_string())
    }

    fn act_slots(
        &mut self,
        task: &Task,
        slots: &[usize],
        observations: &[&EnvObservation],
    ) -> std::result::Result<Vec<Vec<Vec<f32>>>, String> {
        if self.skills.is_none() {
            return self
                .act_batch(task, slots, observations)
                .map_err(|e| e.to_string());
        }
        // TS-Stellar: each episode acts under the skill mixture of its own latents, one prior
        // at a time.
        let mut chunks = Vec::with_capacity(observations.len());
        for (&slot, obs) in slots.iter().zip(observations) {
            self.infer_skill_prior_in(slot, task, obs)
                .map_err(|e| e.to_string())?;
            let mut one = self
                .act_batch(task, &[slot], &[obs])
                .map_err(|e| e.to_string())?;
            chunks.push(one.pop().ok_or("the policy returned no chunk")?);
        }
        Ok(chunks)
    }
}

/// An environment observation as a chunk sample without actions (what the encoders read).
fn env_sample(task: &Task, obs: &EnvObservation) -> ChunkSample {
    ChunkSample {
        task: Arc::new(task.clone()),
        episode: 0,
        frame: 0,
        state: obs.state.clone(),
        images: obs.images.clone(),
        actions: Vec::new(),
        action_dim: 1,
        valid: 0,
    }
}

/// A knowledge snapshot as the policy's prior tensors on `device`: the components that hold a
/// row of the policy's `max_components`-row embedding table, each with its row
/// ([`KnowledgeSnapshot::for_table`]: f_S follows a component through reorders and births).
pub fn prior_tensors(
    snapshot: &KnowledgeSnapshot,
    max_components: usize,
    device: Device,
) -> Result<KnowledgeSnapshotTensors> {
    let snapshot = &snapshot.for_table(max_components);
    let slots: Vec<i64> = snapshot
        .slots
        .iter()
        .map(|s| s.map_or(-1, |s| s as i64))
        .collect();
    let means: Vec<f64> = snapshot.means.iter().flatten().copied().collect();
    let variances: Vec<f64> = snapshot.variances.iter().flatten().copied().collect();
    Ok(KnowledgeSnapshotTensors::new(
        &snapshot.weights,
        &means,
        &variances,
        snapshot.d as i64,
        device,
    )?
    .with_slots(&slots)?)
}

/// One N(0, 1) draw by Box-Muller (rand alone has no normal distribution).
fn standard_normal(rng: &mut StdRng) -> f32 {
    use rand::Rng;
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}
