//! What a run adds to the configuration: the dataset's layout ([`data_spec`]), the run's
//! variant, routing and device joined to the `[model]` table ([`policy_config`]), the run's seed
//! ([`knowledge_config`], [`trainer_config`]) and the multitask bound's pooled schedule
//! ([`multitask_schedule`]). Each operator's configuration is the table itself, not a copy.

use stellar_data::{DType, DatasetSpec};
use stellar_lerobot::keys;
use stellar_policy::{CameraConfig, CameraKind, DataSpec, PolicyConfig};
use stellar_replay::BatchSchedule;
use stellar_trainer::TrainerConfig;

use crate::config::StellarConfig;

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
        // Video features come decoded from the reader, like images.
        .filter(|f| matches!(f.dtype, DType::Image | DType::Video))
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

/// The policy networks of `cfg` for a dataset: the `[model]` table with the run's variant,
/// routing and device and the dataset's layout.
pub fn policy_config(cfg: &StellarConfig, data: DataSpec) -> PolicyConfig {
    PolicyConfig {
        variant: cfg.variant.policy(),
        routing: cfg.variant.routing(cfg.routing),
        device: cfg.device,
        data,
        network: cfg.model.clone(),
    }
}

/// The knowledge space of `cfg`, seeded with the run's seed.
pub fn knowledge_config(cfg: &StellarConfig) -> stellar_knowledge::KnowledgeConfig {
    stellar_knowledge::KnowledgeConfig {
        seed: cfg.seed,
        ..cfg.knowledge.clone()
    }
}

/// The trainer of `cfg`, seeded with the run's seed; a variant without replay keeps none, and
/// SeqLoRA's adapters are `train.lora`, or rank 16 where it sets none (other variants train
/// without adapters whatever `train.lora` says).
pub fn trainer_config(cfg: &StellarConfig) -> TrainerConfig {
    TrainerConfig {
        seed: cfg.seed,
        replay_fraction: if cfg.variant.replays() {
            cfg.train.replay_fraction
        } else {
            0.0
        },
        lora: match cfg.variant.lora() {
            true if cfg.train.lora.is_off() => stellar_trainer::LoraConfig::seqlora(),
            true => cfg.train.lora,
            // Only SeqLoRA trains through adapters; `[train.lora]` sizes its adapters alone.
            false => stellar_trainer::LoraConfig::default(),
        },
        ..cfg.train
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
