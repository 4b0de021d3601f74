//! The policy surface: [`Batch`] and [`Observation`], the [`Policy`] trait (LeRobot's
//! `forward -> (loss, loss_dict)`, `predict_action_chunk`, `select_action`, `reset`) and
//! [`StellarPolicy`], which owns its var store and every network of the configured variant.

use std::collections::{BTreeMap, VecDeque};

use tch::{Device, Kind, Tensor, nn, nn::Module};

use crate::config::{PolicyConfig, Variant};
use crate::ema::{Ema, shadow_name};
use crate::error::{Error, Result};
use crate::knowledge_embed::KnowledgeEmbedding;
use crate::loss::{LossDict, LossTerms, total_loss};
use crate::normalize::Normalizers;
use crate::prior::{KnowledgePrior, KnowledgeSnapshotTensors, check_prior};
use crate::transformer::{Conditioning, DenoisingHead};
use crate::vae::{HierVae, TaskVae, VaeInput, VaeOutput};
use crate::vision::ObservationEncoder;

/// Optimiser group of the encoders and the action head.
pub const GROUP_HEAD: usize = 0;
/// Optimiser group of the latent encoder/decoder (VAE) and the knowledge embedding.
pub const GROUP_LATENT: usize = 1;

/// What the policy sees at one step, batched.
#[derive(Debug)]
pub struct Observation {
    /// Images `[B, 3, H, W]` (float, [0, 1]) keyed by camera name.
    pub images: BTreeMap<String, Tensor>,
    /// Proprioception `[B, P]`.
    pub proprio: Tensor,
    /// Frozen sentence embeddings of the instructions `[B, text.dim]` (see [`crate::text`]).
    pub lang: Tensor,
}

/// A training batch: observations and the demonstrated action chunks.
#[derive(Debug)]
pub struct Batch {
    /// The observations.
    pub obs: Observation,
    /// Demonstrated actions `[B, chunk, A]`.
    pub actions: Tensor,
}

/// A policy as the trainer and the evaluator use it.
pub trait Policy {
    /// Training loss L_total and its terms on a batch (in the policy's current train/eval mode).
    fn forward(&self, batch: &Batch) -> Result<(Tensor, LossDict)>;
    /// A sampled action chunk `[B, chunk, A]` (evaluation mode, no gradient).
    fn predict_action_chunk(&self, obs: &Observation) -> Result<Tensor>;
    /// The next action `[B, A]`, sampling a new chunk when the queue of the last one is empty.
    fn select_action(&mut self, obs: &Observation) -> Result<Tensor>;
    /// Forgets queued actions (call at episode start).
    fn reset(&mut self);
}

/// The token embeddings of an observation.
#[derive(Debug)]
pub struct Embeddings {
    /// e_lang `[B, W]`.
    pub lang: Tensor,
    /// e_obs `[B, N_obs, W]`.
    pub obs: Tensor,
    /// e_proprio `[B, W]`.
    pub proprio: Tensor,
}

#[derive(Debug)]
enum LatentEncoder {
    None,
    Task(TaskVae),
    Hier(HierVae),
}

/// Stellar's policy (or one of its ablations / the ER baseline), per [`PolicyConfig`].
#[derive(Debug)]
pub struct StellarPolicy {
    cfg: PolicyConfig,
    vs: nn::VarStore,
    lang_proj: nn::Linear,
    obs: ObservationEncoder,
    latent: LatentEncoder,
    know: Option<KnowledgeEmbedding>,
    head: DenoisingHead,
    norm: Normalizers,
    ema: Option<Ema>,
    task_prior: Box<dyn KnowledgePrior>,
    skill_prior: Box<dyn KnowledgePrior>,
    train: bool,
    queue: VecDeque<Tensor>,
}

impl StellarPolicy {
    /// Validates `cfg` and builds every network on `cfg.device`, initialised randomly; priors
    /// start as N(0, I) until the knowledge space provides components. Starts in training mode.
    pub fn new(cfg: PolicyConfig) -> Result<Self> {
        cfg.validate()?;
        let device = cfg.device.resolve()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let head_p = root.set_group(GROUP_HEAD);
        let lat_p = root.set_group(GROUP_LATENT);
        let lang_proj = nn::linear(
            &head_p / "lang_proj",
            cfg.text.dim,
            cfg.width,
            Default::default(),
        );
        let obs = ObservationEncoder::new(&(&head_p / "obs"), &cfg);
        let (latent, levels) = match cfg.variant {
            Variant::Er => (LatentEncoder::None, 0),
            Variant::WoVae => (
                LatentEncoder::Task(TaskVae::new(&(&lat_p / "vae"), &cfg, true)),
                1,
            ),
            Variant::WoKs | Variant::TStellar => (
                LatentEncoder::Task(TaskVae::new(&(&lat_p / "vae"), &cfg, false)),
                1,
            ),
            Variant::TsStellar => (
                LatentEncoder::Hier(HierVae::new(&(&lat_p / "hvae"), &cfg)),
                2,
            ),
        };
        let know = (levels > 0).then(|| KnowledgeEmbedding::new(&(&lat_p / "know"), &cfg, levels));
        let head = DenoisingHead::new(&(&head_p / "head"), &cfg);
        let norm = Normalizers::new(
            &root,
            cfg.normalize,
            cfg.data.proprio_dim,
            cfg.data.action_dim,
            cfg.edm.sigma_data,
        );
        // After every trainable variable exists: each gets its shadow.
        let ema = (cfg.ema_decay > 0.0).then(|| Ema::new(&vs, cfg.ema_decay));
        let d = cfg.vae.latent_dim;
        Ok(StellarPolicy {
            task_prior: Box::new(KnowledgeSnapshotTensors::standard_normal(d, device)?),
            skill_prior: Box::new(KnowledgeSnapshotTensors::standard_normal(d, device)?),
            cfg,
            vs,
            lang_proj,
            obs,
            latent,
            know,
            head,
            norm,
            ema,
            train: true,
            queue: VecDeque::new(),
        })
    }

    /// The configuration it was built from.
    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }
    /// Its parameters (build optimisers from this; groups [`GROUP_HEAD`], [`GROUP_LATENT`]).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }
    /// Mutable access to the parameters (loading, freezing).
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }
    /// The device it lives on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }
    /// Number of scalar parameters.
    pub fn num_parameters(&self) -> i64 {
        self.vs
            .trainable_variables()
            .iter()
            .map(|t| t.numel() as i64)
            .sum()
    }
    /// Dropout and sampled routing on (`true`) or off. With `model.ema_decay` set, evaluation
    /// mode also swaps the weights' moving averages in, and training mode swaps them out.
    pub fn set_training(&mut self, train: bool) {
        self.train = train;
        if let Some(ema) = &mut self.ema
            && ema.swapped() == train
        {
            ema.swap();
        }
    }

    /// Moves the weights' moving averages after the task's optimisation step `step` (nothing
    /// without `model.ema_decay`; call in training mode, after the optimiser's update).
    pub fn update_ema(&mut self, step: usize) {
        if let Some(ema) = &mut self.ema {
            ema.update(step);
        }
    }

    /// Every variable by the name it is saved under: in evaluation mode with moving averages
    /// swapped in, each weight and its shadow trade places again, so a checkpoint holds the
    /// trained weights under their own names whatever the mode.
    pub fn saved_variables(&self) -> Vec<(String, Tensor)> {
        let mut vars = self.vs.variables();
        if let Some(ema) = &self.ema
            && ema.swapped()
        {
            for name in ema.names() {
                let shadow = shadow_name(name);
                if let (Some(w), Some(s)) = (vars.remove(name), vars.remove(&shadow)) {
                    vars.insert(name.to_string(), s);
                    vars.insert(shadow, w);
                }
            }
        }
        vars.into_iter().collect()
    }
    /// Whether it is in training mode.
    pub fn is_training(&self) -> bool {
        self.train
    }

    /// Installs the task-level knowledge space (DPMM components for T-Stellar, HDP task
    /// components for TS-Stellar). "w/o KS" keeps N(0, I) and rejects this.
    pub fn set_task_prior(&mut self, prior: Box<dyn KnowledgePrior>) -> Result<()> {
        if self.cfg.variant == Variant::WoKs {
            return Err(Error::config(
                "variant",
                "wo_ks",
                "uses the N(0, I) prior; a knowledge-space prior cannot be set",
            ));
        }
        check_prior(
            prior.as_ref(),
            self.cfg.vae.latent_dim,
            self.cfg.knowledge.max_components,
            self.device(),
        )?;
        self.task_prior = prior;
        Ok(())
    }

    /// Installs the skill-level knowledge space (HDP skill components; TS-Stellar only).
    pub fn set_skill_prior(&mut self, prior: Box<dyn KnowledgePrior>) -> Result<()> {
        if self.cfg.variant != Variant::TsStellar {
            return Err(Error::config(
                "variant",
                format!("{:?}", self.cfg.variant),
                "has no skill level",
            ));
        }
        check_prior(
            prior.as_ref(),
            self.cfg.vae.latent_dim,
            self.cfg.knowledge.max_components,
            self.device(),
        )?;
        self.skill_prior = prior;
        Ok(())
    }

    /// e_lang, e_obs, e_proprio of an observation (checks its shapes).
    pub fn embed(&self, obs: &Observation) -> Result<Embeddings> {
        let dev = self.device();
        let b = obs.lang.size().first().copied().unwrap_or(0);
        if obs.lang.size() != [b, self.cfg.text.dim] || b == 0 {
            return Err(Error::shape(
                "lang",
                format!("[B > 0, {}]", self.cfg.text.dim),
                obs.lang.size(),
            ));
        }
        let lang = self
            .lang_proj
            .forward(&obs.lang.to_device(dev).to_kind(Kind::Float));
        let images: BTreeMap<String, Tensor> = obs
            .images
            .iter()
            .map(|(k, v)| (k.clone(), v.to_device(dev)))
            .collect();
        let proprio = self
            .obs
            .encode_proprio(&self.norm.state(&obs.proprio.to_device(dev)), b)?;
        let e_obs = if self.cfg.data.cameras.is_empty() {
            self.obs.state_token(&proprio)
        } else {
            self.obs.encode_images(&images, &lang)?
        };
        Ok(Embeddings {
            lang,
            obs: e_obs,
            proprio,
        })
    }

    /// The latent encoder's output (None for ER).
    pub fn encode_latent(&self, e: &Embeddings, train: bool) -> Option<VaeOutput> {
        let obs_flat = e.obs.flatten(1, 2);
        let x = VaeInput {
            lang: &e.lang,
            obs: &obs_flat,
            proprio: &e.proprio,
        };
        match &self.latent {
            LatentEncoder::None => None,
            LatentEncoder::Task(v) => Some(v.forward(&x, self.task_prior.as_ref(), train)),
            LatentEncoder::Hier(v) => Some(v.forward(
                &x,
                self.task_prior.as_ref(),
                self.skill_prior.as_ref(),
                train,
            )),
        }
    }

    /// e_know `[B, W]` from the latent levels (None for ER).
    pub fn knowledge_token(&self, vae: &VaeOutput) -> Option<Tensor> {
        let know = self.know.as_ref()?;
        let priors: [&dyn KnowledgePrior; 2] =
            [self.task_prior.as_ref(), self.skill_prior.as_ref()];
        let levels: Vec<(&Tensor, &dyn KnowledgePrior)> = vae
            .levels
            .iter()
            .zip(priors)
            .map(|(l, p)| (&l.z, p))
            .collect();
        Some(know.forward(&levels))
    }

    /// The latents of an observation for the knowledge space, one `[B, D]` tensor per level
    /// (task, then skill): posterior samples when `sample`, posterior means otherwise. Empty
    /// for ER. No gradient.
    pub fn latents(&self, obs: &Observation, sample: bool) -> Result<Vec<Tensor>> {
        tch::no_grad(|| {
            let e = self.embed(obs)?;
            Ok(self
                .encode_latent(&e, sample)
                .map(|v| v.levels.into_iter().map(|l| l.z).collect())
                .unwrap_or_default())
        })
    }

    /// Conditioning tokens and the latent encoder's output.
    pub fn conditioning(
        &self,
        obs: &Observation,
        train: bool,
    ) -> Result<(Conditioning, Option<VaeOutput>)> {
        let e = self.embed(obs)?;
        let vae = self.encode_latent(&e, train);
        let know = vae.as_ref().and_then(|v| self.knowledge_token(v));
        Ok((
            Conditioning {
                know,
                lang: e.lang,
                obs: e.obs,
                proprio: e.proprio,
            },
            vae,
        ))
    }

    /// Merges a task's own samples into the normalisation statistics and fixes the maps for
    /// the task (`states [N, P]`, `actions [N, A]`, one action per sample; call once when the
    /// task starts, never on a resume inside it). Does nothing when normalisation is off.
    pub fn observe_normalization(&mut self, states: &Tensor, actions: &Tensor) -> Result<()> {
        self.norm.observe(states, actions)
    }

    /// Whether the configuration normalises the state or the actions.
    pub fn normalizes(&self) -> bool {
        self.norm.enabled()
    }

    /// The denoising head (for analysis and benchmarks).
    pub fn head(&self) -> &DenoisingHead {
        &self.head
    }

    /// How much the routers listen to e_know and to e_lang. For paired batches `a` and `b` of
    /// the same size (e.g. samples of two tasks), the mean total-variation distance between
    /// `a`'s routing distributions and those with `b`'s e_know put in (`know`), or `b`'s e_lang
    /// put in (`lang`), everything else `a`'s; averaged over the samples, the blocks and the
    /// sampling noise levels. 0: the router ignores that token; 1: it picks disjoint experts.
    /// For scale, `noise` is the same distance between two noise levels of one sample.
    /// Evaluation-mode conditioning, no random numbers, no gradient. None for ER (no e_know).
    pub fn routing_sensitivity(
        &self,
        a: &Observation,
        b: &Observation,
    ) -> Result<Option<RoutingSensitivity>> {
        tch::no_grad(|| {
            let (ca, _) = self.conditioning(a, false)?;
            let (cb, _) = self.conditioning(b, false)?;
            let (Some(know_a), Some(know_b)) = (&ca.know, &cb.know) else {
                return Ok(None);
            };
            if ca.lang.size() != cb.lang.size() {
                return Err(Error::shape(
                    "routing_sensitivity: batch b",
                    format!("{:?}", ca.lang.size()),
                    cb.lang.size(),
                ));
            }
            let with = |know: &Tensor, lang: &Tensor| Conditioning {
                know: Some(know.shallow_clone()),
                lang: lang.shallow_clone(),
                obs: ca.obs.shallow_clone(),
                proprio: ca.proprio.shallow_clone(),
            };
            let (know_swapped, lang_swapped) = (with(know_b, &ca.lang), with(know_a, &cb.lang));
            let (mut know, mut lang, mut n) = (0.0, 0.0, 0.0);
            let mut per_sigma: Vec<Vec<Tensor>> = Vec::new();
            for sigma in self.head.sampling_sigmas() {
                let base = self.head.routing_probs(&ca, sigma);
                let by_know = self.head.routing_probs(&know_swapped, sigma);
                let by_lang = self.head.routing_probs(&lang_swapped, sigma);
                for ((p, q), r) in base.iter().zip(&by_know).zip(&by_lang) {
                    know += total_variation(p, q)?;
                    lang += total_variation(p, r)?;
                    n += 1.0;
                }
                per_sigma.push(base);
            }
            let (mut noise, mut pairs) = (0.0, 0.0);
            for (i, p) in per_sigma.iter().enumerate() {
                for q in &per_sigma[i + 1..] {
                    for (pb, qb) in p.iter().zip(q) {
                        noise += total_variation(pb, qb)?;
                        pairs += 1.0;
                    }
                }
            }
            Ok(Some(RoutingSensitivity {
                know: know / f64::max(n, 1.0),
                lang: lang / f64::max(n, 1.0),
                noise: noise / f64::max(pairs, 1.0),
            }))
        })
    }

    /// Mean router probability of each expert for an observation batch (length E, sums to
    /// one): averaged over the samples, the transformer blocks and the sampling noise levels,
    /// with evaluation-mode conditioning. Draws no random numbers. No gradient.
    pub fn expert_usage(&self, obs: &Observation) -> Result<Vec<f64>> {
        tch::no_grad(|| {
            let (cond, _) = self.conditioning(obs, false)?;
            let probs: Vec<Tensor> = self
                .head
                .sampling_sigmas()
                .into_iter()
                .flat_map(|s| self.head.routing_probs(&cond, s))
                .collect();
            let all = Tensor::cat(&probs, 0);
            let mean = all.mean_dim(0, false, Kind::Double).to_device(Device::Cpu);
            Ok(Vec::<f64>::try_from(&mean)?)
        })
    }

    /// Each sample's expert activations `[B, blocks * E]`: every block's router
    /// probabilities averaged over the sampling noise levels, the blocks side by side (the
    /// vectors of the paper's expert-activation t-SNE). Evaluation-mode conditioning, no
    /// random numbers, no gradient.
    pub fn expert_activations(&self, obs: &Observation) -> Result<Tensor> {
        tch::no_grad(|| {
            let (cond, _) = self.conditioning(obs, false)?;
            let sigmas = self.head.sampling_sigmas();
            let per_sigma: Vec<Vec<Tensor>> = sigmas
                .iter()
                .map(|&s| self.head.routing_probs(&cond, s))
                .collect();
            let blocks = per_sigma.first().map_or(0, Vec::len);
            let per_block: Vec<Tensor> = (0..blocks)
                .map(|b| {
                    let at: Vec<&Tensor> = per_sigma.iter().map(|p| &p[b]).collect();
                    Tensor::stack(&at, 0).mean_dim(0, false, Kind::Float)
                })
                .collect();
            Ok(Tensor::cat(&per_block, 1).to_device(Device::Cpu))
        })
    }

    /// [`Policy::predict_action_chunk`] from given unit-variance initial noise
    /// `[B, chunk, A]`: deterministic, and leaves torch's global generator alone (inspection
    /// must not change what training and evaluation draw).
    pub fn predict_action_chunk_from(&self, obs: &Observation, noise: &Tensor) -> Result<Tensor> {
        tch::no_grad(|| {
            let (cond, _) = self.conditioning(obs, false)?;
            let b = cond.lang.size()[0];
            let want = [b, self.cfg.chunk, self.cfg.data.action_dim];
            if noise.size() != want {
                return Err(Error::shape("noise", format!("{want:?}"), noise.size()));
            }
            Ok(self
                .norm
                .denormalize_actions(&self.head.sample_from(&cond, noise)))
        })
    }

    fn check_actions(&self, actions: &Tensor, b: i64) -> Result<()> {
        let want = [b, self.cfg.chunk, self.cfg.data.action_dim];
        if actions.size() != want {
            return Err(Error::shape("actions", format!("{want:?}"), actions.size()));
        }
        Ok(())
    }

    /// L_total at given noise levels `sigma [B]` (tests and analysis; [`Policy::forward`] draws
    /// them from the training distribution).
    pub fn forward_at(&self, batch: &Batch, sigma: Option<&Tensor>) -> Result<(Tensor, LossDict)> {
        let (cond, vae) = self.conditioning(&batch.obs, self.train)?;
        let b = cond.lang.size()[0];
        self.check_actions(&batch.actions, b)?;
        let actions = self
            .norm
            .actions(&batch.actions.to_device(self.device()).to_kind(Kind::Float));
        let (sm, bal) = match sigma {
            Some(s) => {
                self.head
                    .losses_at(&actions, &s.to_device(self.device()), &cond, self.train)
            }
            None => self.head.losses(&actions, &cond, self.train),
        };
        let zero = || Tensor::zeros([], (Kind::Float, self.device()));
        let (recon_lang, recon_obs, kl) = match vae {
            Some(v) => (v.recon_lang, v.recon_obs, v.kl),
            None => (zero(), zero(), zero()),
        };
        Ok(total_loss(
            &LossTerms {
                sm,
                bal,
                recon_lang,
                recon_obs,
                kl,
            },
            &self.cfg.loss,
        ))
    }
}

impl Policy for StellarPolicy {
    fn forward(&self, batch: &Batch) -> Result<(Tensor, LossDict)> {
        self.forward_at(batch, None)
    }

    fn predict_action_chunk(&self, obs: &Observation) -> Result<Tensor> {
        tch::no_grad(|| {
            let (cond, _) = self.conditioning(obs, false)?;
            Ok(self.norm.denormalize_actions(&self.head.sample(&cond)))
        })
    }

    fn select_action(&mut self, obs: &Observation) -> Result<Tensor> {
        if self.queue.is_empty() {
            let chunk = self.predict_action_chunk(obs)?;
            self.queue
                .extend((0..self.cfg.chunk).map(|t| chunk.select(1, t)));
        }
        self.queue
            .pop_front()
            .ok_or_else(|| Error::config("chunk", self.cfg.chunk, "produced no actions"))
    }

    fn reset(&mut self) {
        self.queue.clear();
    }
}

/// What [`StellarPolicy::routing_sensitivity`] measures: mean total-variation distances of the
/// routing when e_know or e_lang is taken from another batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoutingSensitivity {
    /// Swapping e_know.
    pub know: f64,
    /// Swapping e_lang.
    pub lang: f64,
    /// The same sample at two different sampling noise levels (mean over all pairs of levels):
    /// how much the routing follows the noise level instead.
    pub noise: f64,
}

/// Mean over rows of 0.5 * sum |p - q| for routing distributions `[B, E]`.
fn total_variation(p: &Tensor, q: &Tensor) -> Result<f64> {
    let tv = (p - q)
        .abs()
        .sum_dim_intlist(-1, false, Kind::Double)
        .mean(Kind::Double)
        * 0.5;
    Ok(f64::try_from(&tv)?)
}
