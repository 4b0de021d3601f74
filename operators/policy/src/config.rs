//! [`PolicyConfig`]: every size, rate and switch of the policy networks. Its
//! [`NetworkConfig`] is what a configuration file sets (Stellar's `[model]` table; the paper's
//! values are Stellar's `paper` preset, `pipeline/presets/paper.toml`); `cpu_small` is a tiny
//! network for tests. Each `validate()` names the field and the value.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
pub use crate::normalize::NormalizeConfig;

/// Which network the configuration builds (the paper's method and its ablations, Table 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Experience-replay baseline: the same action head with neither VAE nor knowledge token.
    Er,
    /// "w/o VAE": the latent `z` is a deterministic projection trained only through the action
    /// loss (no reconstruction, no KL); the knowledge token is still computed from it.
    WoVae,
    /// "w/o KS": the T-Stellar VAE whose prior (for KL and knowledge token) is N(0, I).
    WoKs,
    /// T-Stellar: task-centric VAE regularised by the DPMM knowledge space.
    TStellar,
    /// TS-Stellar: hierarchical task/skill VAE regularised by the HDP knowledge space.
    TsStellar,
}

impl Variant {
    /// Every variant, in the paper's order.
    pub const ALL: [Variant; 5] = [
        Variant::Er,
        Variant::WoVae,
        Variant::WoKs,
        Variant::TStellar,
        Variant::TsStellar,
    ];

    /// The name reports use ("T-Stellar", "ER", ...).
    pub fn label(self) -> &'static str {
        match self {
            Variant::Er => "ER",
            Variant::WoVae => "w/o VAE",
            Variant::WoKs => "w/o KS",
            Variant::TStellar => "T-Stellar",
            Variant::TsStellar => "TS-Stellar",
        }
    }

    /// The configuration's spelling (`t_stellar`, ...), also used in file names.
    pub fn slug(self) -> &'static str {
        match self {
            Variant::Er => "er",
            Variant::WoVae => "wo_vae",
            Variant::WoKs => "wo_ks",
            Variant::TStellar => "t_stellar",
            Variant::TsStellar => "ts_stellar",
        }
    }

    /// Whether the network has a knowledge token (and a latent encoder).
    pub fn has_knowledge(self) -> bool {
        self != Variant::Er
    }
    /// Whether the latent encoder is a VAE trained with reconstruction and KL terms.
    pub fn has_vae_losses(self) -> bool {
        matches!(self, Variant::WoKs | Variant::TStellar | Variant::TsStellar)
    }
}

/// What the routers see: which parts of the knowledge embedding (paper Table 5, "Prior-guided
/// Routing ablation"; `z` itself is always part of `f_know`), or MoDE's noise-level routing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoutingAblation {
    /// `f_know = [z || f_R || f_S]`.
    Full,
    /// `f_know = [z]` ("w/o (f_R + f_S)"), and the routers do not see e_know: they route on
    /// `[e_lang || e_noise]` (the knowledge token stays in the transformer's sequence).
    NoKnow,
    /// `f_know = [z || f_R]`.
    FROnly,
    /// `f_know = [z || f_S]`.
    FSOnly,
    /// MoDE's routing: the routers see the noise embedding alone, `f_ro = e_noise` (paper,
    /// "defined in MoDE as the noise embedding"); any knowledge token stays in the sequence,
    /// with `f_know = [z]`.
    Noise,
}

impl RoutingAblation {
    /// Whether the relation embedding `f_R` is used.
    pub fn uses_relation(self) -> bool {
        matches!(self, RoutingAblation::Full | RoutingAblation::FROnly)
    }
    /// Whether the top-K semantic embedding `f_S` is used.
    pub fn uses_semantic(self) -> bool {
        matches!(self, RoutingAblation::Full | RoutingAblation::FSOnly)
    }
    /// Whether the routers see e_know (when the network has one).
    pub fn routes_on_knowledge(self) -> bool {
        !matches!(self, RoutingAblation::NoKnow | RoutingAblation::Noise)
    }
    /// Whether the routers see e_lang.
    pub fn routes_on_language(self) -> bool {
        self != RoutingAblation::Noise
    }
}

/// Where the networks live.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceSpec {
    /// The CPU.
    Cpu,
    /// CUDA device 0 (an error at build time when CUDA is absent).
    Cuda,
    /// CUDA device 0 when available, the CPU otherwise.
    Auto,
}

impl DeviceSpec {
    /// The tch device this resolves to on this machine.
    pub fn resolve(self) -> Result<tch::Device> {
        match self {
            DeviceSpec::Cpu => Ok(tch::Device::Cpu),
            DeviceSpec::Auto => Ok(tch::Device::cuda_if_available()),
            DeviceSpec::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
            DeviceSpec::Cuda => Err(Error::config(
                "device",
                "cuda",
                "CUDA is not available on this machine",
            )),
        }
    }
}

/// Which vision encoder a camera goes through: one FiLM-ResNet per kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraKind {
    /// A fixed third-person camera.
    Static,
    /// A camera on the wrist / gripper.
    Wrist,
}

impl CameraKind {
    /// Stable name, used as the var-store sub-path of its encoder.
    pub fn as_str(self) -> &'static str {
        match self {
            CameraKind::Static => "static",
            CameraKind::Wrist => "wrist",
        }
    }
}

/// One camera of the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Key of its images in a [`crate::Batch`].
    pub name: String,
    /// Which encoder it uses.
    pub kind: CameraKind,
    /// Image height in pixels.
    pub height: i64,
    /// Image width in pixels.
    pub width: i64,
}

/// What the dataset fixes: action and proprio sizes and the cameras.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    /// Action dimension (4 Meta-World, 7 LIBERO, 16 G1).
    pub action_dim: i64,
    /// Proprioceptive state dimension.
    pub proprio_dim: i64,
    /// The cameras, in the order their tokens enter the transformer.
    pub cameras: Vec<CameraConfig>,
}

impl DataSpec {
    /// LIBERO as in the paper's table: 7-d actions, 7 joint + 2 gripper states, a 224x224
    /// agent-view and a 112x112 wrist camera.
    pub fn libero() -> Self {
        DataSpec {
            action_dim: 7,
            proprio_dim: 9,
            cameras: vec![
                CameraConfig {
                    name: "agentview".into(),
                    kind: CameraKind::Static,
                    height: 224,
                    width: 224,
                },
                CameraConfig {
                    name: "wrist".into(),
                    kind: CameraKind::Wrist,
                    height: 112,
                    width: 112,
                },
            ],
        }
    }
}

/// The frozen text encoder's output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextConfig {
    /// Dimension of the sentence embeddings fed in a batch (384 for all-MiniLM-L6-v2).
    pub dim: i64,
}

/// FiLM-conditioned ResNet, one per camera kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Channels of each stage; every stage after the first halves the resolution.
    pub channels: Vec<i64>,
    /// Residual blocks (two 3x3 convs, FiLM after the second norm) per stage.
    pub blocks_per_stage: i64,
    /// Tokens per camera (the feature map is pooled to a grid of this many cells).
    pub tokens_per_camera: i64,
}

/// The latent encoder/decoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VaeConfig {
    /// Size of `z` (and of the skill latent in TS-Stellar).
    pub latent_dim: i64,
    /// Hidden width of every VAE MLP.
    pub hidden: i64,
    /// Hidden layers of the task encoder (4 in T-Stellar, 2 in TS-Stellar).
    pub task_encoder_layers: i64,
    /// Hidden layers of the skill encoder (TS-Stellar only).
    pub skill_encoder_layers: i64,
    /// Linear layers of each decoder.
    pub decoder_layers: i64,
}

/// The knowledge embedding (f_R, f_S).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnowledgeConfig {
    /// Rows of the learnable component-embedding table: the most components a prior may have.
    pub max_components: i64,
    /// How many top components `f_S` sums over.
    pub top_k: i64,
    /// Size of a component embedding `Embed(k)`.
    pub embed_dim: i64,
}

/// The denoising transformer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformerConfig {
    /// Number of blocks.
    pub layers: i64,
    /// Attention heads.
    pub heads: i64,
    /// Hidden size of each SwiGLU expert.
    pub mlp_hidden: i64,
    /// Dropout on attention weights.
    pub attn_dropout: f64,
    /// Dropout on each residual branch.
    pub resid_dropout: f64,
    /// Dropout inside the experts.
    pub mlp_dropout: f64,
}

/// The mixture of experts and its router.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoeConfig {
    /// Number of experts.
    pub experts: i64,
    /// Experts used per sample.
    pub top_k: i64,
    /// Hidden layers of the router MLP.
    pub router_hidden_layers: i64,
    /// Width of those hidden layers.
    pub router_hidden: i64,
    /// Layer-normalise e_know, e_lang and e_noise each before the router sees them, so that
    /// no source dominates f_ro by scale (issue: the routers followed the noise level). Off:
    /// the paper's plain concatenation (and nothing written to the configuration).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub router_input_norm: bool,
}

/// The projection from action tokens to actions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionHeadConfig {
    /// Hidden layers.
    pub hidden_layers: i64,
    /// Their width.
    pub hidden: i64,
}

/// EDM preconditioning, training noise and sampling (Karras et al. 2022, as MoDE uses it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdmConfig {
    /// sigma_data.
    pub sigma_data: f64,
    /// Smallest noise level (training truncation and last sampling level).
    pub sigma_min: f64,
    /// Largest noise level (training truncation and first sampling level).
    pub sigma_max: f64,
    /// Location of the log-logistic training distribution of ln(sigma).
    pub train_loc: f64,
    /// Scale of the log-logistic training distribution.
    pub train_scale: f64,
    /// DDIM steps at inference.
    pub sampling_steps: i64,
}

/// Weights of the terms of L_total.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Weight of the language reconstruction.
    pub beta_lang: f64,
    /// Weight of the observation reconstruction.
    pub beta_obs: f64,
    /// Weight of the knowledge-space KL (paper: 0.001).
    pub beta_kl: f64,
    /// Weight of the load-balancing loss.
    pub beta_bal: f64,
}

/// The networks' sizes, rates and loss weights: the part of the policy a configuration file
/// sets (Stellar's `[model]` table). What a run chooses (variant, routing ablation, device) and
/// what the dataset fixes ([`DataSpec`]) join it in a [`PolicyConfig`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// Action chunk length.
    pub chunk: i64,
    /// Model width (every token).
    pub width: i64,
    /// Text embedding input (default: MiniLM's 384).
    #[serde(default = "TextConfig::minilm")]
    pub text: TextConfig,
    /// Vision encoders.
    pub vision: VisionConfig,
    /// Latent encoder/decoder.
    pub vae: VaeConfig,
    /// Knowledge embedding.
    pub knowledge: KnowledgeConfig,
    /// Denoising transformer.
    pub transformer: TransformerConfig,
    /// Mixture of experts.
    pub moe: MoeConfig,
    /// Action projection.
    pub action_head: ActionHeadConfig,
    /// Diffusion (default: [`EdmConfig::paper`]).
    #[serde(default = "EdmConfig::paper")]
    pub edm: EdmConfig,
    /// Normalisation of the state and the actions from the data seen so far (default: off).
    #[serde(default)]
    pub normalize: NormalizeConfig,
    /// Decay of the moving average of the weights that evaluation uses (0: none, evaluate
    /// the last step's weights; see [`crate::ema`]).
    #[serde(default)]
    pub ema_decay: f64,
    /// Loss weights.
    pub loss: LossWeights,
}

/// Everything that sizes and switches the policy networks: the [`NetworkConfig`] (reachable
/// through `Deref`, so `cfg.transformer.heads` reads it), the run's choices and the dataset's
/// layout. In JSON the network's fields sit beside the others (flattened); [`Self::from_json`]
/// refuses unknown fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Method or ablation.
    pub variant: Variant,
    /// Router-feature ablation.
    pub routing: RoutingAblation,
    /// Where to build it.
    pub device: DeviceSpec,
    /// Action, proprio and camera layout of the dataset.
    pub data: DataSpec,
    /// Sizes, rates and loss weights.
    #[serde(flatten)]
    pub network: NetworkConfig,
}

impl std::ops::Deref for PolicyConfig {
    type Target = NetworkConfig;
    fn deref(&self) -> &NetworkConfig {
        &self.network
    }
}

impl std::ops::DerefMut for PolicyConfig {
    fn deref_mut(&mut self) -> &mut NetworkConfig {
        &mut self.network
    }
}

impl NetworkConfig {
    /// A tiny network that trains in seconds on 2 CPU cores (width 64, 2 blocks).
    pub fn cpu_small(variant: Variant) -> Self {
        NetworkConfig {
            chunk: 10,
            width: 64,
            text: TextConfig::minilm(),
            vision: VisionConfig {
                channels: vec![16, 32],
                blocks_per_stage: 1,
                tokens_per_camera: 4,
            },
            vae: VaeConfig {
                latent_dim: 10,
                hidden: 128,
                task_encoder_layers: if variant == Variant::TsStellar { 1 } else { 2 },
                skill_encoder_layers: 1,
                decoder_layers: 2,
            },
            knowledge: KnowledgeConfig {
                max_components: 32,
                top_k: 2,
                embed_dim: 16,
            },
            transformer: TransformerConfig {
                layers: 2,
                heads: 4,
                mlp_hidden: 128,
                attn_dropout: 0.0,
                resid_dropout: 0.0,
                mlp_dropout: 0.0,
            },
            moe: MoeConfig {
                experts: 4,
                top_k: 2,
                router_hidden_layers: 1,
                router_hidden: 64,
                router_input_norm: false,
            },
            action_head: ActionHeadConfig {
                hidden_layers: 1,
                hidden: 128,
            },
            edm: EdmConfig::paper(),
            normalize: NormalizeConfig::default(),
            ema_decay: 0.0,
            loss: LossWeights::paper(),
        }
    }

    /// Checks every field for `variant`; the error names the first bad field (dotted, as in
    /// the `[model]` table) and its value.
    pub fn validate(&self, variant: Variant) -> Result<()> {
        fn pos(field: &str, v: i64) -> Result<()> {
            if v > 0 {
                Ok(())
            } else {
                Err(Error::config(field, v, "must be positive"))
            }
        }
        fn nonneg(field: &str, v: i64) -> Result<()> {
            if v >= 0 {
                Ok(())
            } else {
                Err(Error::config(field, v, "must be >= 0"))
            }
        }
        fn prob(field: &str, v: f64) -> Result<()> {
            if (0.0..1.0).contains(&v) {
                Ok(())
            } else {
                Err(Error::config(field, v, "must be in [0, 1)"))
            }
        }
        fn weight(field: &str, v: f64) -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, v, "must be finite and >= 0"))
            }
        }
        pos("chunk", self.chunk)?;
        pos("width", self.width)?;
        prob("ema_decay", self.ema_decay)?;
        pos("text.dim", self.text.dim)?;
        if self.vision.channels.is_empty() {
            return Err(Error::config(
                "vision.channels",
                "[]",
                "at least one stage is needed",
            ));
        }
        for (i, &c) in self.vision.channels.iter().enumerate() {
            pos(&format!("vision.channels[{i}]"), c)?;
        }
        pos("vision.blocks_per_stage", self.vision.blocks_per_stage)?;
        pos("vision.tokens_per_camera", self.vision.tokens_per_camera)?;
        pos("vae.latent_dim", self.vae.latent_dim)?;
        pos("vae.hidden", self.vae.hidden)?;
        pos("vae.task_encoder_layers", self.vae.task_encoder_layers)?;
        if variant == Variant::TsStellar {
            pos("vae.skill_encoder_layers", self.vae.skill_encoder_layers)?;
        }
        pos("vae.decoder_layers", self.vae.decoder_layers)?;
        pos("knowledge.max_components", self.knowledge.max_components)?;
        pos("knowledge.top_k", self.knowledge.top_k)?;
        pos("knowledge.embed_dim", self.knowledge.embed_dim)?;
        if self.knowledge.top_k > self.knowledge.max_components {
            return Err(Error::config(
                "knowledge.top_k",
                self.knowledge.top_k,
                "must not exceed knowledge.max_components",
            ));
        }
        pos("transformer.layers", self.transformer.layers)?;
        pos("transformer.heads", self.transformer.heads)?;
        if self.width % self.transformer.heads != 0 {
            return Err(Error::config(
                "transformer.heads",
                self.transformer.heads,
                &format!("must divide width {}", self.width),
            ));
        }
        pos("transformer.mlp_hidden", self.transformer.mlp_hidden)?;
        prob("transformer.attn_dropout", self.transformer.attn_dropout)?;
        prob("transformer.resid_dropout", self.transformer.resid_dropout)?;
        prob("transformer.mlp_dropout", self.transformer.mlp_dropout)?;
        pos("moe.experts", self.moe.experts)?;
        pos("moe.top_k", self.moe.top_k)?;
        if self.moe.top_k > self.moe.experts {
            return Err(Error::config(
                "moe.top_k",
                self.moe.top_k,
                "must not exceed moe.experts",
            ));
        }
        nonneg("moe.router_hidden_layers", self.moe.router_hidden_layers)?;
        pos("moe.router_hidden", self.moe.router_hidden)?;
        nonneg("action_head.hidden_layers", self.action_head.hidden_layers)?;
        pos("action_head.hidden", self.action_head.hidden)?;
        let e = &self.edm;
        if !(e.sigma_data.is_finite() && e.sigma_data > 0.0) {
            return Err(Error::config(
                "edm.sigma_data",
                e.sigma_data,
                "must be finite and > 0",
            ));
        }
        if !(e.sigma_min.is_finite() && e.sigma_min > 0.0) {
            return Err(Error::config(
                "edm.sigma_min",
                e.sigma_min,
                "must be finite and > 0",
            ));
        }
        if !(e.sigma_max.is_finite() && e.sigma_max > e.sigma_min) {
            return Err(Error::config(
                "edm.sigma_max",
                e.sigma_max,
                "must be finite and > edm.sigma_min",
            ));
        }
        if !e.train_loc.is_finite() {
            return Err(Error::config(
                "edm.train_loc",
                e.train_loc,
                "must be finite",
            ));
        }
        if !(e.train_scale.is_finite() && e.train_scale > 0.0) {
            return Err(Error::config(
                "edm.train_scale",
                e.train_scale,
                "must be finite and > 0",
            ));
        }
        pos("edm.sampling_steps", e.sampling_steps)?;
        weight("loss.beta_lang", self.loss.beta_lang)?;
        weight("loss.beta_obs", self.loss.beta_obs)?;
        weight("loss.beta_kl", self.loss.beta_kl)?;
        weight("loss.beta_bal", self.loss.beta_bal)?;
        Ok(())
    }
}

impl PolicyConfig {
    /// `network` for `variant` on the dataset `data`, full routing, on the CPU.
    pub fn new(network: NetworkConfig, data: DataSpec, variant: Variant) -> Self {
        PolicyConfig {
            variant,
            routing: RoutingAblation::Full,
            device: DeviceSpec::Cpu,
            data,
            network,
        }
    }

    /// [`NetworkConfig::cpu_small`] on the CPU (for tests and the CPU demo).
    pub fn cpu_small(data: DataSpec, variant: Variant) -> Self {
        Self::new(NetworkConfig::cpu_small(variant), data, variant)
    }

    /// Parses a JSON configuration (unknown fields are errors) and validates it.
    pub fn from_json(text: &str) -> Result<Self> {
        let cfg = Self::parse_json(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses a JSON configuration without validating it; a field `PolicyConfig` lacks is an
    /// error naming it (the flattened network keeps serde from refusing it).
    pub(crate) fn parse_json(text: &str) -> Result<Self> {
        fn unknown(
            given: &serde_json::Value,
            known: &serde_json::Value,
            at: &str,
        ) -> Option<String> {
            let (serde_json::Value::Object(g), serde_json::Value::Object(k)) = (given, known)
            else {
                return None;
            };
            g.iter().find_map(|(key, v)| match k.get(key) {
                None => Some(format!("{at}{key}")),
                Some(kv) => unknown(v, kv, &format!("{at}{key}.")),
            })
        }
        let given: serde_json::Value = serde_json::from_str(text)?;
        let cfg: PolicyConfig = serde_json::from_value(given.clone())?;
        if let Some(key) = unknown(&given, &serde_json::to_value(&cfg)?, "") {
            return Err(Error::config(&key, "(given)", "unknown field"));
        }
        Ok(cfg)
    }

    /// Number of observation tokens: all cameras' tokens, or one state token for a
    /// state-only dataset (no cameras: the proprio state is the observation).
    pub fn obs_tokens(&self) -> i64 {
        if self.data.cameras.is_empty() {
            1
        } else {
            self.vision.tokens_per_camera * self.data.cameras.len() as i64
        }
    }

    /// Checks every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<()> {
        fn pos(field: &str, v: i64) -> Result<()> {
            if v > 0 {
                Ok(())
            } else {
                Err(Error::config(field, v, "must be positive"))
            }
        }
        pos("data.action_dim", self.data.action_dim)?;
        pos("data.proprio_dim", self.data.proprio_dim)?;
        let min_side = 1i64 << self.vision.channels.len().max(1);
        for (i, c) in self.data.cameras.iter().enumerate() {
            if c.name.is_empty() {
                return Err(Error::config(
                    &format!("data.cameras[{i}].name"),
                    "\"\"",
                    "must not be empty",
                ));
            }
            if self.data.cameras[..i].iter().any(|o| o.name == c.name) {
                return Err(Error::config(
                    &format!("data.cameras[{i}].name"),
                    &c.name,
                    "duplicate camera name",
                ));
            }
            for (f, v) in [("height", c.height), ("width", c.width)] {
                if v < min_side {
                    return Err(Error::config(
                        &format!("data.cameras[{i}].{f}"),
                        v,
                        &format!(
                            "must be at least {min_side} for {} vision stages",
                            self.vision.channels.len()
                        ),
                    ));
                }
            }
        }
        self.network.validate(self.variant)
    }
}

impl TextConfig {
    /// all-MiniLM-L6-v2's sentence embeddings (384 wide).
    pub fn minilm() -> Self {
        TextConfig { dim: 384 }
    }
}

impl EdmConfig {
    /// sigma_data 0.5, sigma in [1e-3, 80], ln(sigma) log-logistic(ln 0.5, 0.5), 10 DDIM steps.
    pub fn paper() -> Self {
        EdmConfig {
            sigma_data: 0.5,
            sigma_min: 1e-3,
            sigma_max: 80.0,
            train_loc: 0.5f64.ln(),
            train_scale: 0.5,
            sampling_steps: 10,
        }
    }
}

impl LossWeights {
    /// beta_kl = 0.001 from the paper's table; the paper does not list the others, so the
    /// reconstructions weigh 1 and the load balance 0.01 (Switch Transformer's alpha).
    pub fn paper() -> Self {
        LossWeights {
            beta_lang: 1.0,
            beta_obs: 1.0,
            beta_kl: 0.001,
            beta_bal: 0.01,
        }
    }
}
