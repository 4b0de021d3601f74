//! From the file form of the configuration to each operator's runtime configuration.

use stellar_data::{DType, DatasetSpec};
use stellar_lerobot::keys;
use stellar_policy::{
    CameraConfig, CameraKind, DataSpec, DeviceSpec, PolicyConfig, RoutingAblation,
};
use stellar_replay::BatchSchedule;
use stellar_trainer::TrainerConfig;

use crate::config::{KnowledgeModel, ObsModel, Routing, StellarConfig, Variant};

/// Camera names that are wrist (in-hand) cameras, by the conventions of the datasets we read.
fn is_wrist(key: &str) -> bool {
    let k = key.to_ascii_lowercase();
    k.contains("wrist") || k.contains("hand") || k.contains("gripper")
}

/// The policy's view of a dataset: action and state widths, cameras by feature key.
pub fn data_spec(spec: &DatasetSpec) -> anyhow::Result<DataSpec> {
    let width = |key: &str| -> anyhow::Result<i64> {
        let f = spec
            .feature(key)
            .ok_or_else(|| anyhow::anyhow!("the dataset has no `{key}` feature"))?;
        Ok(f.numel() as i64)
    };
    let cameras = spec
        .cameras()
        .filter(|f| matches!(f.dtype, DType::Image))
        .map(|f| -> anyhow::Result<CameraConfig> {
            let (h, w) = match f.shape.as_slice() {
                [h, w, _] => (*h as i64, *w as i64),
                other => {
                    anyhow::bail!("camera `{}` has shape {other:?}, expected [H, W, C]", f.key)
                }
            };
            // Frames and environments key images by the bare camera name.
            let name = f
                .key
                .strip_prefix(keys::IMAGES_PREFIX)
                .unwrap_or(&f.key)
                .to_string();
            Ok(CameraConfig {
                name,
                kind: if is_wrist(&f.key) {
                    CameraKind::Wrist
                } else {
                    CameraKind::Static
                },
                height: h,
                width: w,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(DataSpec {
        action_dim: width(keys::ACTION)?,
        proprio_dim: width(keys::STATE)?,
        cameras,
    })
}

/// The policy variant a configuration trains (the multitask bound trains T-Stellar).
pub fn policy_variant(v: Variant) -> stellar_policy::Variant {
    match v {
        Variant::Er => stellar_policy::Variant::Er,
        Variant::WoVae => stellar_policy::Variant::WoVae,
        Variant::WoKs => stellar_policy::Variant::WoKs,
        Variant::TStellar | Variant::Multitask => stellar_policy::Variant::TStellar,
        Variant::TsStellar => stellar_policy::Variant::TsStellar,
    }
}

/// The policy networks of `cfg` for a dataset.
pub fn policy_config(cfg: &StellarConfig, data: DataSpec) -> PolicyConfig {
    let m = &cfg.model;
    let mut p = PolicyConfig::cpu_small(data, policy_variant(cfg.variant));
    p.routing = match cfg.routing {
        Routing::Full => RoutingAblation::Full,
        Routing::NoKnow => RoutingAblation::NoKnow,
        Routing::FROnly => RoutingAblation::FROnly,
        Routing::FSOnly => RoutingAblation::FSOnly,
    };
    p.device = match cfg.device.as_str() {
        "cuda" => DeviceSpec::Cuda,
        "auto" => DeviceSpec::Auto,
        _ => DeviceSpec::Cpu,
    };
    p.chunk = m.chunk as i64;
    p.width = m.width as i64;
    p.vision.channels = m.vision_channels.iter().map(|&c| c as i64).collect();
    p.vision.blocks_per_stage = m.vision_blocks_per_stage as i64;
    p.vision.tokens_per_camera = m.tokens_per_camera as i64;
    p.vae.latent_dim = m.latent_dim as i64;
    p.vae.hidden = m.vae_hidden as i64;
    p.vae.task_encoder_layers = m.task_encoder_layers as i64;
    p.vae.skill_encoder_layers = m.skill_encoder_layers as i64;
    p.vae.decoder_layers = m.decoder_layers as i64;
    p.knowledge.max_components = m.max_components as i64;
    p.knowledge.top_k = m.semantic_top_k as i64;
    p.knowledge.embed_dim = m.component_embed_dim as i64;
    p.transformer.layers = m.layers as i64;
    p.transformer.heads = m.heads as i64;
    p.transformer.mlp_hidden = m.mlp_hidden as i64;
    p.transformer.attn_dropout = m.attn_dropout;
    p.transformer.resid_dropout = m.resid_dropout;
    p.transformer.mlp_dropout = m.mlp_dropout;
    p.moe.experts = m.experts as i64;
    p.moe.top_k = m.top_k as i64;
    p.moe.router_hidden_layers = m.router_hidden_layers as i64;
    p.moe.router_hidden = m.router_hidden as i64;
    p.action_head.hidden = m.action_hidden as i64;
    p.loss.beta_lang = cfg.train.beta_lang;
    p.loss.beta_obs = cfg.train.beta_obs;
    p.loss.beta_kl = cfg.train.beta_kl;
    p.loss.beta_bal = cfg.train.beta_bal;
    p
}

/// The knowledge space of `cfg`.
pub fn knowledge_config(cfg: &StellarConfig) -> stellar_knowledge::KnowledgeConfig {
    let k = &cfg.knowledge;
    stellar_knowledge::KnowledgeConfig {
        model: match k.model {
            KnowledgeModel::Dpmm => stellar_knowledge::ModelKind::Dpmm,
            KnowledgeModel::Hdp => stellar_knowledge::ModelKind::Hdp,
        },
        obs: match k.obs {
            ObsModel::Diag => stellar_knowledge::ObsKind::Diag,
            ObsModel::Full => stellar_knowledge::ObsKind::Full,
        },
        gamma0: k.gamma0,
        gamma1: k.gamma1,
        sf: k.sf,
        kappa0: k.kappa0,
        birth_threshold: Some(k.birth_threshold),
        batches: k.batches,
        laps: k.laps,
        seed: cfg.seed,
        ..stellar_knowledge::KnowledgeConfig::default()
    }
}

/// The trainer's schedule of `cfg`.
pub fn trainer_config(cfg: &StellarConfig) -> TrainerConfig {
    TrainerConfig {
        schedule: BatchSchedule {
            steps_per_task: cfg.train.steps_per_task,
            batch_size: cfg.train.batch_size,
            n_dp: cfg.train.n_dp,
            n_max: cfg.train.n_max,
            k_know: cfg.train.k_know,
        },
        lr: cfg.train.lr,
        weight_decay: cfg.train.weight_decay,
        grad_clip: 1.0,
        replay_fraction: cfg.replay.fraction,
        seed: cfg.seed,
    }
}

/// The multitask upper bound's schedule over `tasks` tasks: one pooled stage as long as the
/// whole continual run (`steps_per_task * M` steps), knowledge updates over the same span
/// (`n_max * M`) on `k_know * M` latents (what the continual knowledge space holds after M
/// tasks), the rest of `t` unchanged.
pub fn multitask_schedule(t: TrainerConfig, tasks: usize) -> TrainerConfig {
    let m = tasks.max(1);
    TrainerConfig {
        schedule: BatchSchedule {
            steps_per_task: t.schedule.steps_per_task * m,
            n_max: t.schedule.n_max * m,
            k_know: t.schedule.k_know * m,
            ..t.schedule
        },
        ..t
    }
}
