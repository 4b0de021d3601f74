//! Stellar's TOML configuration: file form, presets, validation.
//!
//! A configuration file names a preset and overrides what it changes:
//!
//! ```toml
//! preset = "cpu-small"
//! variant = "er"
//!
//! [train]
//! steps_per_task = 200
//! ```
//!
//! The preset's tables are merged key by key under the file's. Unknown keys and out-of-range
//! values are errors that name the key and the file. Every network size lives here, so the same
//! code runs the CPU demo and the paper-scale model.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The presets that ship with Stellar, by name.
pub const PRESETS: &[(&str, &str)] = &[
    ("cpu-small", include_str!("../presets/cpu-small.toml")),
    ("cw10-cpu", include_str!("../presets/cw10-cpu.toml")),
    ("paper", include_str!("../presets/paper.toml")),
];

/// A configuration error: always names where the configuration came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The TOML did not parse, or a key is unknown or has the wrong type.
    #[error("{origin}: {message}")]
    Parse {
        /// File path or preset name.
        origin: String,
        /// The TOML deserializer's message (names the key and the line).
        message: String,
    },
    /// A value is out of its range.
    #[error("{origin}: `{key}` = {value}: {why}")]
    Invalid {
        /// File path or preset name.
        origin: String,
        /// Dotted key, e.g. `model.top_k`.
        key: String,
        /// The offending value.
        value: String,
        /// The rule it breaks.
        why: String,
    },
    /// The named preset does not exist.
    #[error("{origin}: unknown preset `{name}` (known: {known})")]
    UnknownPreset {
        /// File path or "--preset".
        origin: String,
        /// The name asked for.
        name: String,
        /// The names that exist.
        known: String,
    },
}

/// Which Stellar variant (or baseline) to train; the network and data stay the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Experience replay only: the same network without VAE and knowledge token.
    Er,
    /// The knowledge token without the VAE: routing on the raw embeddings.
    WoVae,
    /// The VAE with an N(0, I) prior instead of the knowledge space.
    WoKs,
    /// Task-centric knowledge space (DP mixture).
    TStellar,
    /// Task-skill hierarchical knowledge space (HDP).
    TsStellar,
    /// Upper bound: T-Stellar trained on all tasks at once.
    Multitask,
}

impl Variant {
    /// The name reports use ("T-Stellar", "ER", ...).
    pub fn label(self) -> &'static str {
        match self {
            Variant::Er => "ER",
            Variant::WoVae => "w/o VAE",
            Variant::WoKs => "w/o KS",
            Variant::TStellar => "T-Stellar",
            Variant::TsStellar => "TS-Stellar",
            Variant::Multitask => "Multitask",
        }
    }

    /// Whether the variant fits a knowledge space (T-Stellar, TS-Stellar, w/o VAE, and the
    /// multitask bound, which trains T-Stellar).
    pub fn has_knowledge_space(self) -> bool {
        matches!(
            self,
            Variant::TStellar | Variant::TsStellar | Variant::WoVae | Variant::Multitask
        )
    }

    /// The configuration's spelling (`t_stellar`, ...), used in file names.
    pub fn slug(self) -> &'static str {
        match self {
            Variant::Er => "er",
            Variant::WoVae => "wo_vae",
            Variant::WoKs => "wo_ks",
            Variant::TStellar => "t_stellar",
            Variant::TsStellar => "ts_stellar",
            Variant::Multitask => "multitask",
        }
    }
}

/// Which knowledge features reach the router (the paper's routing ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Routing {
    /// `[z || f_R || f_S]`.
    Full,
    /// No knowledge token in the router (MoDE-style noise routing plus language).
    NoKnow,
    /// The relation embedding `f_R` only.
    FROnly,
    /// The top-K semantic embedding `f_S` only.
    FSOnly,
}

/// The network: encoders, VAE and the MoE diffusion transformer (paper Table 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Token width of the transformer and every projected embedding.
    pub width: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads (must divide `width`).
    pub heads: usize,
    /// Hidden size of each SwiGLU expert.
    pub mlp_hidden: usize,
    /// Experts per MoE layer.
    pub experts: usize,
    /// Experts chosen per token.
    pub top_k: usize,
    /// Dimension of the task-centric latent z.
    pub latent_dim: usize,
    /// Actions predicted per chunk.
    pub chunk: usize,
    /// Attention dropout.
    pub attn_dropout: f64,
    /// Residual dropout.
    pub resid_dropout: f64,
    /// Dropout inside the experts.
    pub mlp_dropout: f64,
    /// VAE hidden width.
    pub vae_hidden: usize,
    /// MLP layers of the task encoder (T-Stellar 4, TS-Stellar 2).
    pub task_encoder_layers: usize,
    /// MLP layers of the skill encoder (TS-Stellar).
    pub skill_encoder_layers: usize,
    /// MLP layers of the VAE decoder.
    pub decoder_layers: usize,
    /// Hidden layers of the router.
    pub router_hidden_layers: usize,
    /// Width of the router's hidden layers.
    pub router_hidden: usize,
    /// Hidden width of the action projection.
    pub action_hidden: usize,
    /// Channels of each stage of the FiLM-ResNet (from scratch).
    pub vision_channels: Vec<usize>,
    /// Residual blocks per FiLM-ResNet stage.
    pub vision_blocks_per_stage: usize,
    /// Visual tokens per camera.
    pub tokens_per_camera: usize,
    /// Side of the static camera's image.
    pub image_size: usize,
    /// Side of the wrist camera's image.
    pub wrist_image_size: usize,
    /// Top-K components in the semantic embedding f_S.
    pub semantic_top_k: usize,
    /// Size of the learnable component-embedding table (the most components f_S can name).
    pub max_components: usize,
    /// Width of a component embedding in f_S.
    pub component_embed_dim: usize,
}

/// Which Dirichlet-process model the knowledge space is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KnowledgeModel {
    /// DP mixture (bnpy `DPMixtureModel`), T-Stellar.
    Dpmm,
    /// HDP topic model (bnpy `HDPTopicModel`), TS-Stellar.
    Hdp,
}

/// Observation model of each knowledge component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsModel {
    /// Diagonal Gaussian (Normal-Gamma per dimension), bnpy `DiagGauss`.
    Diag,
    /// Full Gaussian (Normal-Wishart), bnpy `Gauss`.
    Full,
}

/// The knowledge space and its memoized VB (paper Table 6, Appendix B).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnowledgeConfig {
    /// DPMM or HDP.
    pub model: KnowledgeModel,
    /// Component observation model.
    pub obs: ObsModel,
    /// Stick-breaking concentration gamma0.
    pub gamma0: f64,
    /// Stick-breaking gamma1.
    pub gamma1: f64,
    /// Prior covariance scale sF.
    pub sf: f64,
    /// Prior mean precision kappa0.
    pub kappa0: f64,
    /// Fewest points a born component needs.
    pub birth_threshold: usize,
    /// Batches memoVB splits the knowledge sample into.
    pub batches: usize,
    /// memoVB laps per knowledge update.
    pub laps: usize,
}

/// Optimisation and Algorithm 2's schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Batch size.
    pub batch_size: usize,
    /// Training steps per task.
    pub steps_per_task: usize,
    /// Weight of the language reconstruction loss.
    pub beta_lang: f64,
    /// Weight of the observation reconstruction loss.
    pub beta_obs: f64,
    /// Weight of the knowledge KL.
    pub beta_kl: f64,
    /// Weight of the load-balancing loss.
    pub beta_bal: f64,
    /// Update the knowledge space every `n_dp` steps ...
    pub n_dp: usize,
    /// ... while the step is below `n_max`.
    pub n_max: usize,
    /// Latents sampled from the knowledge buffer per update.
    pub k_know: usize,
    /// Torch intra-op threads (0: torch's default). On a 2-core machine shared with the
    /// simulator, one thread is fastest.
    pub torch_threads: usize,
}

/// The experience-replay buffer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// Fraction of each finished task's demonstrations kept (paper: 1%).
    pub fraction: f64,
}

/// Closed-loop evaluation after each task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Rollouts per task and stage.
    pub episodes_per_task: usize,
    /// Step limit of one rollout.
    pub max_steps: usize,
}

/// A whole, validated Stellar configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StellarConfig {
    /// The preset this configuration starts from.
    pub preset: String,
    /// Variant or baseline.
    pub variant: Variant,
    /// Routing features.
    pub routing: Routing,
    /// `cpu`, `cuda` or `auto` (CUDA when available).
    pub device: String,
    /// Seed of every random number generator.
    pub seed: u64,
    /// Network sizes.
    pub model: ModelConfig,
    /// Knowledge space.
    pub knowledge: KnowledgeConfig,
    /// Training.
    pub train: TrainConfig,
    /// Replay.
    pub replay: ReplayConfig,
    /// Evaluation.
    pub eval: EvalConfig,
}

fn preset_table(name: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    let text = PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| ConfigError::UnknownPreset {
            origin: origin.to_string(),
            name: name.to_string(),
            known: PRESETS
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })?;
    text.parse::<toml::Table>().map_err(|e| ConfigError::Parse {
        origin: format!("preset {name}"),
        message: e.to_string(),
    })
}

/// Merges `over` into `base`, table by table, so a file overrides single keys of its preset.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

impl StellarConfig {
    /// One of the shipped presets.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let table = preset_table(name, "--preset")?;
        Self::from_table(table, &format!("preset {name}"))
    }

    /// Parses configuration text; `origin` names it in errors. Without a `preset` key the
    /// file starts from `cpu-small`.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let over = text
            .parse::<toml::Table>()
            .map_err(|e| ConfigError::Parse {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
        let name = match over.get("preset") {
            None => "cpu-small".to_string(),
            Some(toml::Value::String(s)) => s.clone(),
            Some(other) => {
                return Err(ConfigError::Invalid {
                    origin: origin.to_string(),
                    key: "preset".into(),
                    value: other.to_string(),
                    why: "must be a preset name (a string)".into(),
                });
            }
        };
        let mut table = preset_table(&name, origin)?;
        merge(&mut table, over);
        table.insert("preset".into(), toml::Value::String(name));
        Self::from_table(table, origin)
    }

    /// Reads and validates a configuration file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    fn from_table(table: toml::Table, origin: &str) -> Result<Self, ConfigError> {
        // The path-tracking deserializer names the key of a type error ("train.lr: ...").
        let config: Self = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(
            |e: serde_path_to_error::Error<toml::de::Error>| {
                let path = e.path().to_string();
                let message = e.into_inner().message().to_string();
                ConfigError::Parse {
                    origin: origin.to_string(),
                    message: if path == "." || path.is_empty() {
                        message
                    } else {
                        format!("`{path}`: {message}")
                    },
                }
            },
        )?;
        config.validate(origin)?;
        Ok(config)
    }

    /// The configuration as TOML (every key, the preset's values resolved).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot render: {e}"))
    }

    /// Checks every range; the error names the key.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, value: String, why: &str| ConfigError::Invalid {
            origin: origin.to_string(),
            key: key.to_string(),
            value,
            why: why.to_string(),
        };
        let positive: [(&str, usize); 26] = [
            ("train.steps_per_task", self.train.steps_per_task),
            ("eval.episodes_per_task", self.eval.episodes_per_task),
            ("eval.max_steps", self.eval.max_steps),
            ("model.router_hidden", self.model.router_hidden),
            (
                "model.vision_blocks_per_stage",
                self.model.vision_blocks_per_stage,
            ),
            ("model.component_embed_dim", self.model.component_embed_dim),
            ("model.width", self.model.width),
            ("model.layers", self.model.layers),
            ("model.heads", self.model.heads),
            ("model.mlp_hidden", self.model.mlp_hidden),
            ("model.experts", self.model.experts),
            ("model.top_k", self.model.top_k),
            ("model.latent_dim", self.model.latent_dim),
            ("model.chunk", self.model.chunk),
            ("model.vae_hidden", self.model.vae_hidden),
            ("model.task_encoder_layers", self.model.task_encoder_layers),
            ("model.decoder_layers", self.model.decoder_layers),
            ("model.action_hidden", self.model.action_hidden),
            ("model.tokens_per_camera", self.model.tokens_per_camera),
            ("model.image_size", self.model.image_size),
            ("model.wrist_image_size", self.model.wrist_image_size),
            ("model.max_components", self.model.max_components),
            ("knowledge.batches", self.knowledge.batches),
            ("knowledge.laps", self.knowledge.laps),
            ("train.batch_size", self.train.batch_size),
            ("train.n_dp", self.train.n_dp),
        ];
        for (key, v) in positive {
            if v == 0 {
                return Err(bad(key, v.to_string(), "must be at least 1"));
            }
        }
        // A variant with a knowledge space must fit it at least once per task.
        if self.variant.has_knowledge_space() {
            for (key, v) in [
                ("train.n_max", self.train.n_max),
                ("train.k_know", self.train.k_know),
            ] {
                if v == 0 {
                    return Err(bad(
                        key,
                        "0".into(),
                        &format!(
                            "{} fits its knowledge space every train.n_dp steps below \
                             train.n_max on train.k_know latents: it must be at least 1",
                            self.variant.label()
                        ),
                    ));
                }
            }
        }
        if !self.model.width.is_multiple_of(self.model.heads) {
            return Err(bad(
                "model.heads",
                self.model.heads.to_string(),
                &format!("must divide model.width = {}", self.model.width),
            ));
        }
        if self.model.top_k > self.model.experts {
            return Err(bad(
                "model.top_k",
                self.model.top_k.to_string(),
                &format!("cannot exceed model.experts = {}", self.model.experts),
            ));
        }
        if self.model.semantic_top_k == 0 || self.model.semantic_top_k > self.model.max_components {
            return Err(bad(
                "model.semantic_top_k",
                self.model.semantic_top_k.to_string(),
                &format!(
                    "must be in 1..=model.max_components = {}",
                    self.model.max_components
                ),
            ));
        }
        if self.variant == Variant::TsStellar && self.model.skill_encoder_layers == 0 {
            return Err(bad(
                "model.skill_encoder_layers",
                "0".into(),
                "TS-Stellar needs a skill encoder (at least 1 layer)",
            ));
        }
        let unit: [(&str, f64); 4] = [
            ("model.attn_dropout", self.model.attn_dropout),
            ("model.resid_dropout", self.model.resid_dropout),
            ("model.mlp_dropout", self.model.mlp_dropout),
            ("replay.fraction", self.replay.fraction),
        ];
        for (key, v) in unit {
            if !(0.0..=1.0).contains(&v) || (key.contains("dropout") && v >= 1.0) {
                return Err(bad(
                    key,
                    v.to_string(),
                    "must be in [0, 1) for dropout, [0, 1] for fractions",
                ));
            }
        }
        let strictly_positive: [(&str, f64); 5] = [
            ("knowledge.gamma0", self.knowledge.gamma0),
            ("knowledge.gamma1", self.knowledge.gamma1),
            ("knowledge.sf", self.knowledge.sf),
            ("knowledge.kappa0", self.knowledge.kappa0),
            ("train.lr", self.train.lr),
        ];
        for (key, v) in strictly_positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, v.to_string(), "must be a finite number > 0"));
            }
        }
        let non_negative: [(&str, f64); 5] = [
            ("train.weight_decay", self.train.weight_decay),
            ("train.beta_lang", self.train.beta_lang),
            ("train.beta_obs", self.train.beta_obs),
            ("train.beta_kl", self.train.beta_kl),
            ("train.beta_bal", self.train.beta_bal),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, v.to_string(), "must be a finite number >= 0"));
            }
        }
        if self.knowledge.model == KnowledgeModel::Hdp && self.variant == Variant::TStellar {
            return Err(bad(
                "knowledge.model",
                "\"hdp\"".into(),
                "T-Stellar uses the DP mixture; set variant = \"ts_stellar\" for the HDP",
            ));
        }
        if !matches!(self.device.as_str(), "cpu" | "cuda" | "auto") {
            return Err(bad(
                "device",
                format!("{:?}", self.device),
                "must be \"cpu\", \"cuda\" or \"auto\"",
            ));
        }
        if self.model.vision_channels.is_empty() || self.model.vision_channels.contains(&0) {
            return Err(bad(
                "model.vision_channels",
                format!("{:?}", self.model.vision_channels),
                "needs at least one stage, each with at least 1 channel",
            ));
        }
        Ok(())
    }
}
