//! The MoE denoising transformer (paper Section 3.4 and Appendix C, after MoDE): tokens
//! [e_noise, e_know?, e_lang, e_obs..., e_proprio, e_act...], pre-norm blocks of full
//! self-attention then a routed MoE feed-forward, the action tokens projected back to actions,
//! EDM-preconditioned into a denoiser D(x, sigma), with the score-matching loss and the
//! DDIM sampler.

use tch::{Kind, Tensor, nn, nn::Module};

use crate::config::{EdmConfig, PolicyConfig};
use crate::edm::{ddim_sample, exponential_schedule, precondition, sample_training_sigma};
use crate::mlp::Mlp;
use crate::moe::{MoeFeedForward, Router, Routing, load_balancing_loss};
use crate::posenc::sinusoidal;

/// The conditioning tokens of a batch, all of width W.
#[derive(Debug)]
pub struct Conditioning {
    /// e_know `[B, W]` (absent in the ER baseline).
    pub know: Option<Tensor>,
    /// e_lang `[B, W]`.
    pub lang: Tensor,
    /// e_obs `[B, N_obs, W]`.
    pub obs: Tensor,
    /// e_proprio `[B, W]`.
    pub proprio: Tensor,
}

/// Multi-head self-attention over all tokens.
#[derive(Debug)]
struct Attention {
    qkv: nn::Linear,
    proj: nn::Linear,
    heads: i64,
    dropout: f64,
}

impl Attention {
    fn new(p: &nn::Path, cfg: &PolicyConfig) -> Self {
        let w = cfg.width;
        Attention {
            qkv: nn::linear(p / "qkv", w, 3 * w, Default::default()),
            proj: nn::linear(p / "proj", w, w, Default::default()),
            heads: cfg.transformer.heads,
            dropout: cfg.transformer.attn_dropout,
        }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let (b, t, w) = x.size3().unwrap_or((0, 0, 0));
        let hd = w / self.heads;
        let qkv = self
            .qkv
            .forward(x)
            .view([b, t, 3, self.heads, hd])
            .permute([2, 0, 3, 1, 4]);
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        let p = if train { self.dropout } else { 0.0 };
        let y =
            Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, p, false, None, false);
        self.proj
            .forward(&y.transpose(1, 2).contiguous().view([b, t, w]))
    }
}

/// One block: x + Drop(Attn(LN x)), then x + Drop(MoE(LN x)) with its own router.
#[derive(Debug)]
struct Block {
    ln1: nn::LayerNorm,
    attn: Attention,
    ln2: nn::LayerNorm,
    router: Router,
    moe: MoeFeedForward,
    resid_dropout: f64,
}

impl Block {
    fn new(p: &nn::Path, cfg: &PolicyConfig, route_dim: i64) -> Self {
        let w = cfg.width;
        Block {
            ln1: nn::layer_norm(p / "ln1", vec![w], Default::default()),
            attn: Attention::new(&(p / "attn"), cfg),
            ln2: nn::layer_norm(p / "ln2", vec![w], Default::default()),
            router: Router::new(&(p / "router"), cfg, route_dim),
            moe: MoeFeedForward::new(&(p / "moe"), cfg),
            resid_dropout: cfg.transformer.resid_dropout,
        }
    }

    fn forward_t(&self, x: &Tensor, f_ro: &Tensor, train: bool) -> (Tensor, Routing) {
        let x = x + self
            .attn
            .forward_t(&self.ln1.forward(x), train)
            .dropout(self.resid_dropout, train);
        let routing = self.router.forward(f_ro, train);
        let y = self
            .moe
            .forward_t(&self.ln2.forward(&x), &routing, train)
            .dropout(self.resid_dropout, train);
        (x + y, routing)
    }
}

/// The denoising transformer with its input/output projections and the EDM wrapper.
#[derive(Debug)]
pub struct DenoisingHead {
    noise_mlp: Mlp,
    act_in: nn::Linear,
    pos: Tensor,
    blocks: Vec<Block>,
    ln_f: nn::LayerNorm,
    act_out: Mlp,
    edm: EdmConfig,
    width: i64,
    chunk: i64,
    action_dim: i64,
    /// Whether the routers see e_know (not in ER, nor with `no_know` or `noise` routing).
    route_know: bool,
    /// Whether the routers see e_lang (not with MoDE's `noise` routing).
    route_lang: bool,
    /// With `moe.router_input_norm`: one layer norm per routing source, in f_ro's order.
    route_norms: Vec<nn::LayerNorm>,
}

impl DenoisingHead {
    /// Sub-paths `noise_mlp`, `act_in`, `pos` (learned per-token embedding), `block{i}`, `ln_f`,
    /// `act_out`.
    pub fn new(p: &nn::Path, cfg: &PolicyConfig) -> Self {
        let w = cfg.width;
        let has_know = cfg.variant.has_knowledge();
        // e_noise, e_know?, e_lang, obs tokens, e_proprio, action tokens.
        let tokens = 1 + i64::from(has_know) + 1 + cfg.obs_tokens() + 1 + cfg.chunk;
        // The `no_know` ablation keeps the knowledge token in the sequence but routes on
        // [e_lang || e_noise] alone; MoDE's `noise` routing on e_noise alone.
        let route_know = has_know && cfg.routing.routes_on_knowledge();
        let route_lang = cfg.routing.routes_on_language();
        let route_dim = w * (1 + i64::from(route_lang) + i64::from(route_know));
        let a = &cfg.action_head;
        DenoisingHead {
            noise_mlp: Mlp::new(&(p / "noise_mlp"), w, w, w, 1),
            act_in: nn::linear(p / "act_in", cfg.data.action_dim, w, Default::default()),
            pos: p.var(
                "pos",
                &[tokens, w],
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            ),
            blocks: (0..cfg.transformer.layers)
                .map(|i| Block::new(&(p / format!("block{i}")), cfg, route_dim))
                .collect(),
            ln_f: nn::layer_norm(p / "ln_f", vec![w], Default::default()),
            act_out: Mlp::new(
                &(p / "act_out"),
                w,
                a.hidden,
                cfg.data.action_dim,
                a.hidden_layers,
            ),
            edm: cfg.edm.clone(),
            width: w,
            chunk: cfg.chunk,
            action_dim: cfg.data.action_dim,
            route_know,
            route_lang,
            route_norms: if cfg.moe.router_input_norm {
                [(route_know, "know"), (route_lang, "lang"), (true, "noise")]
                    .iter()
                    .filter(|(on, _)| *on)
                    .map(|(_, s)| s)
                    .map(|s| {
                        nn::layer_norm(p / format!("route_norm_{s}"), vec![w], Default::default())
                    })
                    .collect()
            } else {
                Vec::new()
            },
        }
    }

    /// The routing features [e_know || e_lang || e_noise] (no e_know in the ER baseline and
    /// the `no_know` ablation; e_noise alone with MoDE's `noise` routing).
    pub fn routing_features(&self, cond: &Conditioning, e_noise: &Tensor) -> Tensor {
        let mut sources: Vec<&Tensor> = Vec::with_capacity(3);
        if let Some(k) = cond.know.as_ref().filter(|_| self.route_know) {
            sources.push(k);
        }
        if self.route_lang {
            sources.push(&cond.lang);
        }
        sources.push(e_noise);
        if self.route_norms.is_empty() {
            return Tensor::cat(&sources, -1);
        }
        let normed: Vec<Tensor> = sources
            .iter()
            .zip(&self.route_norms)
            .map(|(x, ln)| ln.forward(x))
            .collect();
        Tensor::cat(&normed, -1)
    }

    /// Each block's router probabilities `[B, E]` at noise level `sigma`. The router sees only
    /// [e_know || e_lang || e_noise], never the noisy actions, so this is exactly the routing
    /// of a denoising step at `sigma`.
    pub fn routing_probs(&self, cond: &Conditioning, sigma: f64) -> Vec<Tensor> {
        let b = cond.lang.size()[0];
        let s = Tensor::full([b], sigma, (Kind::Float, cond.lang.device()));
        let c = precondition(&s, self.edm.sigma_data);
        let f_ro = self.routing_features(cond, &self.noise_token(&c.c_noise));
        self.blocks
            .iter()
            .map(|blk| blk.router.forward(&f_ro, false).probs)
            .collect()
    }

    /// e_noise `[B, W]` from c_noise `[B]`.
    pub fn noise_token(&self, c_noise: &Tensor) -> Tensor {
        self.noise_mlp.forward(&sinusoidal(c_noise, self.width))
    }

    /// The raw network F(c_in x, c_noise) `[B, chunk, A]` and each block's routing.
    pub fn network(
        &self,
        x_in: &Tensor,
        c_noise: &Tensor,
        cond: &Conditioning,
        train: bool,
    ) -> (Tensor, Vec<Routing>) {
        let e_noise = self.noise_token(c_noise);
        let f_ro = self.routing_features(cond, &e_noise);
        let mut toks = vec![e_noise.unsqueeze(1)];
        if let Some(k) = &cond.know {
            toks.push(k.unsqueeze(1));
        }
        toks.push(cond.lang.unsqueeze(1));
        toks.push(cond.obs.shallow_clone());
        toks.push(cond.proprio.unsqueeze(1));
        toks.push(self.act_in.forward(x_in));
        let mut h = Tensor::cat(&toks, 1) + self.pos.unsqueeze(0);
        let mut routings = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            let (nh, r) = b.forward_t(&h, &f_ro, train);
            h = nh;
            routings.push(r);
        }
        let t = h.size()[1];
        let act = self.ln_f.forward(&h.narrow(1, t - self.chunk, self.chunk));
        (self.act_out.forward(&act), routings)
    }

    /// The preconditioned denoiser D(x, sigma) = c_skip x + c_out F(c_in x, c_noise), `sigma [B]`.
    pub fn denoise(
        &self,
        x: &Tensor,
        sigma: &Tensor,
        cond: &Conditioning,
        train: bool,
    ) -> (Tensor, Vec<Routing>) {
        let c = precondition(sigma, self.edm.sigma_data);
        let v = |t: &Tensor| t.view([-1, 1, 1]);
        let (f, r) = self.network(&(x * v(&c.c_in)), &c.c_noise, cond, train);
        (x * v(&c.c_skip) + f * v(&c.c_out), r)
    }

    /// Score matching on `actions [B, chunk, A]` at sigma drawn from the training distribution:
    /// E[alpha(sigma) |D(a + sigma eps) - a|^2] with alpha = 1 / c_out^2, computed as the
    /// equivalent MSE between F and its target (a - c_skip x) / c_out; and the load-balancing
    /// loss averaged over blocks.
    pub fn losses(&self, actions: &Tensor, cond: &Conditioning, train: bool) -> (Tensor, Tensor) {
        let b = actions.size()[0];
        let sigma = sample_training_sigma(b, &self.edm, actions.device());
        self.losses_at(actions, &sigma, cond, train)
    }

    /// [`Self::losses`] at given noise levels `sigma [B]`.
    pub fn losses_at(
        &self,
        actions: &Tensor,
        sigma: &Tensor,
        cond: &Conditioning,
        train: bool,
    ) -> (Tensor, Tensor) {
        let v = |t: &Tensor| t.view([-1, 1, 1]);
        let x = actions + actions.randn_like() * v(sigma);
        let c = precondition(sigma, self.edm.sigma_data);
        let (f, routings) = self.network(&(&x * v(&c.c_in)), &c.c_noise, cond, train);
        let target = (actions - &x * v(&c.c_skip)) / v(&c.c_out);
        let l_sm = f.mse_loss(&target, tch::Reduction::Mean);
        let l_bal = Tensor::stack(
            &routings.iter().map(load_balancing_loss).collect::<Vec<_>>(),
            0,
        )
        .mean(Kind::Float);
        (l_sm, l_bal)
    }

    /// An action chunk `[B, chunk, A]` by `sampling_steps` DDIM steps from sigma_max to
    /// sigma_min (exponential schedule), evaluation-mode routing.
    pub fn sample(&self, cond: &Conditioning) -> Tensor {
        let b = cond.lang.size()[0];
        let dev = cond.lang.device();
        let noise = Tensor::randn([b, self.chunk, self.action_dim], (Kind::Float, dev));
        self.sample_from(cond, &noise)
    }

    /// The noise levels [`Self::sample`] visits, sigma_max down to sigma_min.
    pub fn sampling_sigmas(&self) -> Vec<f64> {
        exponential_schedule(
            self.edm.sampling_steps,
            self.edm.sigma_min,
            self.edm.sigma_max,
        )
    }

    /// [`Self::sample`] from given unit-variance initial noise `[B, chunk, A]`, so a caller
    /// can sample without drawing from torch's global generator.
    pub fn sample_from(&self, cond: &Conditioning, noise: &Tensor) -> Tensor {
        let b = cond.lang.size()[0];
        let dev = cond.lang.device();
        let sigmas = self.sampling_sigmas();
        let x = noise.to_device(dev).to_kind(Kind::Float) * self.edm.sigma_max;
        ddim_sample(x, &sigmas, |x, s| {
            self.denoise(x, &Tensor::full([b], s, (Kind::Float, dev)), cond, false)
                .0
        })
    }
}
