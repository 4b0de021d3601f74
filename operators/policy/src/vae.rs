//! The task-centric latent encoders (paper Section 3.3 and Appendix C, Figure "VAE structure").
//!
//! * [`TaskVae`] (T-Stellar, and "w/o KS" with an N(0, I) prior): an MLP encoder over
//!   [e_lang || e_obs || e_proprio] gives (mu, logvar) of z, reparameterised; an MLP decoder
//!   reconstructs the detached [e_lang || e_obs]; L_KL = sum_k p_k KL(q(z|x) || N(mu_k, var_k)).
//!   With `deterministic` ("w/o VAE") z = mu and there is neither decoder nor KL.
//! * [`HierVae`] (TS-Stellar): a task latent from [e_lang || e_obs || e_proprio] decoding
//!   e_lang, and a skill latent from [z_task || e_obs] decoding e_obs, each KL-regularised
//!   against its own level of the HDP knowledge space.

use tch::{Kind, Tensor, nn, nn::Module};

use crate::config::PolicyConfig;
use crate::mlp::Mlp;
use crate::prior::{KnowledgePrior, mixture_kl};

/// One latent level: its sample and the posterior's parameters.
#[derive(Debug)]
pub struct Latent {
    /// z (a reparameterised sample while training, the mean at evaluation).
    pub z: Tensor,
    /// Posterior mean.
    pub mu: Tensor,
    /// Posterior log-variance (zeros for a deterministic encoder).
    pub logvar: Tensor,
}

/// What a latent encoder returns: its levels (task, then skill) and its losses (scalars).
#[derive(Debug)]
pub struct VaeOutput {
    /// Task latent first; TS-Stellar adds the skill latent.
    pub levels: Vec<Latent>,
    /// MSE of the reconstructed language embedding.
    pub recon_lang: Tensor,
    /// MSE of the reconstructed observation embeddings.
    pub recon_obs: Tensor,
    /// Batch mean of the mixture KL (sum over levels for TS-Stellar).
    pub kl: Tensor,
}

/// The encoders' inputs: the token embeddings, flattened per sample.
#[derive(Debug)]
pub struct VaeInput<'a> {
    /// e_lang `[B, W]`.
    pub lang: &'a Tensor,
    /// e_obs flattened `[B, N_obs * W]`.
    pub obs: &'a Tensor,
    /// e_proprio `[B, W]`.
    pub proprio: &'a Tensor,
}

fn gaussian(head: &Tensor, latent: i64, train: bool) -> Latent {
    let parts = head.split(latent, -1);
    let (mu, logvar) = (parts[0].shallow_clone(), parts[1].clamp(-20.0, 10.0));
    let z = if train {
        &mu + (&logvar * 0.5).exp() * mu.randn_like()
    } else {
        mu.shallow_clone()
    };
    Latent { z, mu, logvar }
}

fn mse(pred: &Tensor, target: &Tensor) -> Tensor {
    pred.mse_loss(&target.detach(), tch::Reduction::Mean)
}

/// T-Stellar's VAE (or, deterministic, the "w/o VAE" projection).
#[derive(Debug)]
pub struct TaskVae {
    encoder: Mlp,
    decoder: Option<Mlp>,
    latent: i64,
    lang_dim: i64,
}

impl TaskVae {
    /// Sub-paths `p / "encoder"`, `p / "decoder"` (absent when `deterministic`).
    pub fn new(p: &nn::Path, cfg: &PolicyConfig, deterministic: bool) -> Self {
        let w = cfg.width;
        let obs = cfg.obs_tokens() * w;
        let v = &cfg.vae;
        let out = if deterministic {
            v.latent_dim
        } else {
            2 * v.latent_dim
        };
        let encoder = Mlp::new(
            &(p / "encoder"),
            2 * w + obs,
            v.hidden,
            out,
            v.task_encoder_layers,
        );
        let decoder = (!deterministic).then(|| {
            Mlp::new(
                &(p / "decoder"),
                v.latent_dim,
                v.hidden,
                w + obs,
                v.decoder_layers - 1,
            )
        });
        TaskVae {
            encoder,
            decoder,
            latent: v.latent_dim,
            lang_dim: w,
        }
    }

    /// Encodes, samples, decodes and scores against `prior`.
    pub fn forward(&self, x: &VaeInput, prior: &dyn KnowledgePrior, train: bool) -> VaeOutput {
        let h = self
            .encoder
            .forward(&Tensor::cat(&[x.lang, x.obs, x.proprio], -1));
        let Some(decoder) = &self.decoder else {
            let zero = Tensor::zeros([], (Kind::Float, h.device()));
            let latent = Latent {
                z: h.shallow_clone(),
                logvar: h.zeros_like(),
                mu: h,
            };
            return VaeOutput {
                levels: vec![latent],
                recon_lang: zero.shallow_clone(),
                recon_obs: zero.shallow_clone(),
                kl: zero,
            };
        };
        let lat = gaussian(&h, self.latent, train);
        let rec = decoder.forward(&lat.z);
        let recon_lang = mse(&rec.narrow(-1, 0, self.lang_dim), x.lang);
        let recon_obs = mse(
            &rec.narrow(-1, self.lang_dim, rec.size()[1] - self.lang_dim),
            x.obs,
        );
        let p = prior.responsibilities(&lat.z);
        let kl = mixture_kl(&lat.mu, &lat.logvar, &p, prior).mean(Kind::Float);
        VaeOutput {
            levels: vec![lat],
            recon_lang,
            recon_obs,
            kl,
        }
    }
}

/// TS-Stellar's hierarchical task/skill VAE.
#[derive(Debug)]
pub struct HierVae {
    task_encoder: Mlp,
    skill_encoder: Mlp,
    lang_decoder: Mlp,
    obs_decoder: Mlp,
    latent: i64,
}

impl HierVae {
    /// Sub-paths `p / "task_encoder"`, `"skill_encoder"`, `"lang_decoder"`, `"obs_decoder"`.
    pub fn new(p: &nn::Path, cfg: &PolicyConfig) -> Self {
        let w = cfg.width;
        let obs = cfg.obs_tokens() * w;
        let v = &cfg.vae;
        let l = v.latent_dim;
        HierVae {
            task_encoder: Mlp::new(
                &(p / "task_encoder"),
                2 * w + obs,
                v.hidden,
                2 * l,
                v.task_encoder_layers,
            ),
            skill_encoder: Mlp::new(
                &(p / "skill_encoder"),
                l + obs,
                v.hidden,
                2 * l,
                v.skill_encoder_layers,
            ),
            lang_decoder: Mlp::new(&(p / "lang_decoder"), l, v.hidden, w, v.decoder_layers - 1),
            obs_decoder: Mlp::new(&(p / "obs_decoder"), l, v.hidden, obs, v.decoder_layers - 1),
            latent: l,
        }
    }

    /// Task level against `task_prior`, skill level against `skill_prior`.
    pub fn forward(
        &self,
        x: &VaeInput,
        task_prior: &dyn KnowledgePrior,
        skill_prior: &dyn KnowledgePrior,
        train: bool,
    ) -> VaeOutput {
        let task = gaussian(
            &self
                .task_encoder
                .forward(&Tensor::cat(&[x.lang, x.obs, x.proprio], -1)),
            self.latent,
            train,
        );
        let skill = gaussian(
            &self
                .skill_encoder
                .forward(&Tensor::cat(&[&task.z, x.obs], -1)),
            self.latent,
            train,
        );
        let recon_lang = mse(&self.lang_decoder.forward(&task.z), x.lang);
        let recon_obs = mse(&self.obs_decoder.forward(&skill.z), x.obs);
        let kl_task = mixture_kl(
            &task.mu,
            &task.logvar,
            &task_prior.responsibilities(&task.z),
            task_prior,
        );
        let kl_skill = mixture_kl(
            &skill.mu,
            &skill.logvar,
            &skill_prior.responsibilities(&skill.z),
            skill_prior,
        );
        let kl = (kl_task + kl_skill).mean(Kind::Float);
        VaeOutput {
            levels: vec![task, skill],
            recon_lang,
            recon_obs,
            kl,
        }
    }
}
