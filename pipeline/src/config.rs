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
//! values are errors that name the key and the file; a key that moved names its new place.
//!
//! Each table is the configuration type of the crate that uses it, embedded whole:
//! `[model]` is [`stellar_policy::NetworkConfig`], `[knowledge]`
//! [`stellar_knowledge::KnowledgeConfig`], `[train]` [`stellar_trainer::TrainerConfig`] (with
//! `stellar_replay::BatchSchedule`'s keys in it). What only the pipeline knows is modelled here:
//! the [`Variant`] a run trains (a policy variant learned task after task, or the multitask
//! bound), `[eval]`, and the run's `seed`, which seeds the trainer and the knowledge space
//! (`train.seed` and `knowledge.seed` are not keys). The dataset's layout and the device are
//! joined at run time (`crate::setup`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use stellar_eval::EvalConfig;
use stellar_knowledge::{KnowledgeConfig, ModelKind};
use stellar_policy::{DeviceSpec, NetworkConfig, RoutingAblation};
use stellar_trainer::TrainerConfig;

/// The policy's variants (what [`Variant::Continual`] learns), re-exported for callers.
pub use stellar_policy::Variant as PolicyVariant;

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
    /// A value is out of its range (the operator crate's check, with its message).
    #[error("{origin}: `{key}`: {why}")]
    Rejected {
        /// File path or preset name.
        origin: String,
        /// Dotted key, e.g. `knowledge.gamma0`.
        key: String,
        /// The rule it breaks, with the value.
        why: String,
    },
    /// A key of an older layout: it moved, or it is gone.
    #[error("{origin}: `{old}` is no longer a key: {instead}")]
    Moved {
        /// File path.
        origin: String,
        /// The old dotted key.
        old: String,
        /// What to write instead (names the new key).
        instead: String,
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

/// What a run trains: a policy variant learned task after task, one of the paper's baselines
/// beside ER, or the multitask bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Continual learning with one of the policy's variants (spelled as it: `t_stellar`, ...).
    Continual(stellar_policy::Variant),
    /// A baseline of the paper's tables on ER's network (`mode`, `seqft`, `seqlora`).
    Baseline(Baseline),
    /// Upper bound (`multitask`): T-Stellar trained on all tasks at once.
    Multitask,
}

/// The paper's baselines that share ER's network (the same diffusion MoE action head, no VAE,
/// no knowledge space) and differ in what the routers see, what is replayed and what trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// MoDE (`mode`): routers on the noise embedding alone (`f_ro = e_noise`, as MoDE defines
    /// it), 1% replay.
    Mode,
    /// Sequential fine-tuning (`seqft`): ER's network and routing, no replay: the floor that
    /// says what replay saves.
    SeqFt,
    /// Sequential LoRA (`seqlora`): ER's network; from the second task on the base weights are
    /// frozen and LoRA adapters in every linear layer learn the task, merged into the base
    /// after it; no replay.
    SeqLora,
}

impl Baseline {
    /// Every baseline, in the order reports list them.
    pub const ALL: [Baseline; 3] = [Baseline::Mode, Baseline::SeqFt, Baseline::SeqLora];

    fn label(self) -> &'static str {
        match self {
            Baseline::Mode => "MoDE",
            Baseline::SeqFt => "SeqFT",
            Baseline::SeqLora => "SeqLoRA",
        }
    }

    fn slug(self) -> &'static str {
        match self {
            Baseline::Mode => "mode",
            Baseline::SeqFt => "seqft",
            Baseline::SeqLora => "seqlora",
        }
    }
}

impl Variant {
    /// Every variant a run can name, in the order reports list them.
    pub fn all() -> Vec<Variant> {
        stellar_policy::Variant::ALL
            .into_iter()
            .map(Variant::Continual)
            .chain(Baseline::ALL.into_iter().map(Variant::Baseline))
            .chain([Variant::Multitask])
            .collect()
    }

    /// The name reports use ("T-Stellar", "ER", "MoDE", ..., "Multitask").
    pub fn label(self) -> &'static str {
        match self {
            Variant::Continual(v) => v.label(),
            Variant::Baseline(b) => b.label(),
            Variant::Multitask => "Multitask",
        }
    }

    /// The configuration's spelling (`t_stellar`, ..., `mode`, `multitask`), used in file
    /// names.
    pub fn slug(self) -> &'static str {
        match self {
            Variant::Continual(v) => v.slug(),
            Variant::Baseline(b) => b.slug(),
            Variant::Multitask => "multitask",
        }
    }

    /// The policy variant it trains (the baselines train ER's network, the multitask bound
    /// T-Stellar).
    pub fn policy(self) -> stellar_policy::Variant {
        match self {
            Variant::Continual(v) => v,
            Variant::Baseline(_) => stellar_policy::Variant::Er,
            Variant::Multitask => stellar_policy::Variant::TStellar,
        }
    }

    /// What the routers see in a run of this variant whose configuration asks for `routing`:
    /// MoDE routes on the noise embedding whatever the configuration says.
    pub fn routing(self, routing: RoutingAblation) -> RoutingAblation {
        match self {
            Variant::Baseline(Baseline::Mode) => RoutingAblation::Noise,
            _ => routing,
        }
    }

    /// Whether the variant keeps a replay buffer (all but sequential fine-tuning and LoRA).
    pub fn replays(self) -> bool {
        !matches!(self, Variant::Baseline(Baseline::SeqFt | Baseline::SeqLora))
    }

    /// Whether the variant learns later tasks through merged LoRA adapters.
    pub fn lora(self) -> bool {
        self == Variant::Baseline(Baseline::SeqLora)
    }

    /// What the routers see, in words, for `stellar config` and the report.
    pub fn router_input(self, routing: RoutingAblation) -> &'static str {
        let routing = self.routing(routing);
        let know = self.policy().has_knowledge() && routing.routes_on_knowledge();
        match (know, routing.routes_on_language()) {
            (true, _) => "[e_know || e_lang || e_noise]",
            (false, true) => "[e_lang || e_noise]",
            (false, false) => "e_noise",
        }
    }

    /// What the variant replays, in words, for `stellar config` and the report.
    pub fn replay_note(self, fraction: f64) -> String {
        if self.replays() {
            format!("{}% of every earlier task's samples", 100.0 * fraction)
        } else {
            "nothing (no replay buffer)".into()
        }
    }

    /// What learns each task, in words, for `stellar config` and the report.
    pub fn learns_note(self) -> &'static str {
        if self.lora() {
            "everything on the first task, then only LoRA adapters of the linear layers (rank 16 \
             unless train.lora says), merged after each task"
        } else {
            "every weight"
        }
    }

    /// Whether the variant fits a knowledge space (T-Stellar, TS-Stellar, w/o VAE, and the
    /// multitask bound, which trains T-Stellar).
    pub fn has_knowledge_space(self) -> bool {
        stellar_trainer::space_kind(self.policy()).is_some()
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.slug())
    }
}

impl FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let all = Variant::all();
        all.iter().copied().find(|v| v.slug() == s).ok_or_else(|| {
            let known: Vec<&str> = all.iter().map(|v| v.slug()).collect();
            format!("unknown variant `{s}` (known: {})", known.join(", "))
        })
    }
}

impl Serialize for Variant {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.slug())
    }
}

impl<'de> Deserialize<'de> for Variant {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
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
    pub routing: RoutingAblation,
    /// `cpu`, `cuda` or `auto` (CUDA when available).
    pub device: DeviceSpec,
    /// Seed of every random number generator (the trainer's and the knowledge space's).
    pub seed: u64,
    /// The policy networks.
    pub model: NetworkConfig,
    /// Knowledge space and its memoized VB.
    pub knowledge: KnowledgeConfig,
    /// Algorithm 2's schedule, the optimiser and the replay share.
    pub train: TrainerConfig,
    /// Evaluation.
    pub eval: EvalConfig,
}

/// Keys of the layout before each table was its operator's type: (old key, what to write).
const MOVED: &[(&str, &str)] = &[
    ("model.layers", "`model.transformer.layers`"),
    ("model.heads", "`model.transformer.heads`"),
    ("model.mlp_hidden", "`model.transformer.mlp_hidden`"),
    ("model.attn_dropout", "`model.transformer.attn_dropout`"),
    ("model.resid_dropout", "`model.transformer.resid_dropout`"),
    ("model.mlp_dropout", "`model.transformer.mlp_dropout`"),
    ("model.experts", "`model.moe.experts`"),
    ("model.top_k", "`model.moe.top_k`"),
    (
        "model.router_hidden_layers",
        "`model.moe.router_hidden_layers`",
    ),
    ("model.router_hidden", "`model.moe.router_hidden`"),
    ("model.latent_dim", "`model.vae.latent_dim`"),
    ("model.vae_hidden", "`model.vae.hidden`"),
    (
        "model.task_encoder_layers",
        "`model.vae.task_encoder_layers`",
    ),
    (
        "model.skill_encoder_layers",
        "`model.vae.skill_encoder_layers`",
    ),
    ("model.decoder_layers", "`model.vae.decoder_layers`"),
    ("model.action_hidden", "`model.action_head.hidden`"),
    ("model.vision_channels", "`model.vision.channels`"),
    (
        "model.vision_blocks_per_stage",
        "`model.vision.blocks_per_stage`",
    ),
    (
        "model.tokens_per_camera",
        "`model.vision.tokens_per_camera`",
    ),
    ("model.semantic_top_k", "`model.knowledge.top_k`"),
    ("model.max_components", "`model.knowledge.max_components`"),
    ("model.component_embed_dim", "`model.knowledge.embed_dim`"),
    ("train.beta_lang", "`model.loss.beta_lang`"),
    ("train.beta_obs", "`model.loss.beta_obs`"),
    ("train.beta_kl", "`model.loss.beta_kl`"),
    ("train.beta_bal", "`model.loss.beta_bal`"),
    ("replay.fraction", "`train.replay_fraction`"),
    (
        "model.image_size",
        "remove it: camera image sizes come from the dataset",
    ),
    (
        "model.wrist_image_size",
        "remove it: camera image sizes come from the dataset",
    ),
];

/// Operator fields the run fills from the top-level `seed`: not keys of a file.
const RUN_TIME: &[(&str, &str)] = &[("train", "seed"), ("knowledge", "seed")];

/// `StellarConfig`'s keys in order, `[knowledge]` and `[train]` without their seed.
#[derive(Serialize)]
struct Rendered<'a> {
    preset: &'a str,
    variant: Variant,
    routing: RoutingAblation,
    device: DeviceSpec,
    seed: u64,
    model: &'a NetworkConfig,
    knowledge: toml::Table,
    train: toml::Table,
    eval: &'a EvalConfig,
}

/// The value at a dotted key of `table`, if any.
fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let (first, rest) = key.split_once('.').unwrap_or((key, ""));
    let value = table.get(first)?;
    if rest.is_empty() {
        Some(value)
    } else {
        lookup(value.as_table()?, rest)
    }
}

/// The first key of `given` that `known` (the configuration rendered back) lacks.
fn unknown_key(given: &toml::Table, known: &toml::Table, prefix: &str) -> Option<String> {
    for (key, value) in given {
        let path = format!("{prefix}{key}");
        match (value, known.get(key)) {
            (_, None) => return Some(path),
            (toml::Value::Table(g), Some(toml::Value::Table(k))) => {
                if let Some(bad) = unknown_key(g, k, &format!("{path}.")) {
                    return Some(bad);
                }
            }
            _ => {}
        }
    }
    None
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
        for (old, instead) in MOVED {
            if lookup(&over, old).is_some() {
                return Err(ConfigError::Moved {
                    origin: origin.to_string(),
                    old: old.to_string(),
                    instead: if instead.starts_with('`') {
                        format!("it is now {instead}")
                    } else {
                        instead.to_string()
                    },
                });
            }
        }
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
        for (section, field) in RUN_TIME {
            if lookup(&table, &format!("{section}.{field}")).is_some() {
                return Err(ConfigError::Rejected {
                    origin: origin.to_string(),
                    key: format!("{section}.{field}"),
                    why: "is not a key: it is the run's `seed` (set `seed` at the top)".into(),
                });
            }
        }
        // The path-tracking deserializer names the key of a type error ("train.lr: ...").
        let mut config: Self = serde_path_to_error::deserialize(toml::Value::Table(table.clone()))
            .map_err(|e: serde_path_to_error::Error<toml::de::Error>| {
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
            })?;
        // `[train]` flattens the batch schedule, so serde cannot refuse its unknown keys:
        // every key given must come back when the configuration is rendered.
        if let Some(key) = unknown_key(&table, &config.table(), "") {
            return Err(ConfigError::Parse {
                origin: origin.to_string(),
                message: format!("unknown key `{key}`"),
            });
        }
        config.train.seed = config.seed;
        config.knowledge.seed = config.seed;
        config.validate(origin)?;
        Ok(config)
    }

    /// The configuration as a TOML table, without the fields the run fills.
    fn table(&self) -> toml::Table {
        toml::Table::try_from(self.rendered()).unwrap_or_default()
    }

    /// The configuration in the file's order, without the fields the run fills.
    fn rendered(&self) -> Rendered<'_> {
        let without = |section: &str, value: Result<toml::Table, toml::ser::Error>| {
            let mut table = value.unwrap_or_default();
            for (s, field) in RUN_TIME {
                if *s == section {
                    table.remove(*field);
                }
            }
            table
        };
        Rendered {
            preset: &self.preset,
            variant: self.variant,
            routing: self.routing,
            device: self.device,
            seed: self.seed,
            model: &self.model,
            knowledge: without("knowledge", toml::Table::try_from(&self.knowledge)),
            train: without("train", toml::Table::try_from(self.train)),
            eval: &self.eval,
        }
    }

    /// The configuration as TOML (every key, the preset's values resolved).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.rendered()).unwrap_or_else(|e| format!("# cannot render: {e}"))
    }

    /// Checks every range, each table with its operator crate's check; the error names the key.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, value: String, why: &str| ConfigError::Invalid {
            origin: origin.to_string(),
            key: key.to_string(),
            value,
            why: why.to_string(),
        };
        let rejected = |key: String, why: String| ConfigError::Rejected {
            origin: origin.to_string(),
            key,
            why,
        };
        self.model
            .validate(self.variant.policy())
            .map_err(|e| match e {
                stellar_policy::Error::Config {
                    field,
                    value,
                    reason,
                } => bad(&format!("model.{field}"), value, &reason),
                other => rejected("model".into(), other.to_string()),
            })?;
        self.knowledge.validate().map_err(|e| match e {
            stellar_knowledge::Error::Config { field, reason } => {
                rejected(format!("knowledge.{field}"), reason)
            }
            other => rejected("knowledge".into(), other.to_string()),
        })?;
        self.train
            .validate(self.variant.has_knowledge_space())
            .map_err(|e| match e {
                stellar_trainer::Error::Config { key, value, reason } => bad(key, value, &reason),
                // The schedule's message names its key and, for a knowledge space, the rule.
                other => ConfigError::Parse {
                    origin: origin.to_string(),
                    message: format!("{} ({})", other, self.variant.label()),
                },
            })?;
        self.eval.validate().map_err(|e| match e {
            stellar_eval::Error::Config { key, value, reason } => bad(key, value, &reason),
            other => ConfigError::Parse {
                origin: origin.to_string(),
                message: other.to_string(),
            },
        })?;
        if self.knowledge.model == ModelKind::Hdp
            && self.variant == Variant::Continual(stellar_policy::Variant::TStellar)
        {
            return Err(bad(
                "knowledge.model",
                "\"hdp\"".into(),
                "T-Stellar uses the DP mixture; set variant = \"ts_stellar\" for the HDP",
            ));
        }
        if self.eval.execute as i64 > self.model.chunk {
            return Err(bad(
                "eval.execute",
                self.eval.execute.to_string(),
                &format!(
                    "executes more actions than a chunk holds (model.chunk = {})",
                    self.model.chunk
                ),
            ));
        }
        Ok(())
    }
}
