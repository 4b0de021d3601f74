//! Shared helpers: a tiny data layout and random batches.
#![allow(dead_code)]

use std::collections::BTreeMap;

use stellar_policy::{
    Batch, CameraConfig, CameraKind, DataSpec, DeviceSpec, NetworkConfig, Observation,
    PolicyConfig, Variant,
};
use tch::{Kind, Tensor};

/// Two small cameras (one of each kind), 4-d actions, 6-d proprio.
pub fn tiny_spec() -> DataSpec {
    DataSpec {
        action_dim: 4,
        proprio_dim: 6,
        cameras: vec![
            CameraConfig {
                name: "front".into(),
                kind: CameraKind::Static,
                height: 32,
                width: 32,
            },
            CameraConfig {
                name: "wrist".into(),
                kind: CameraKind::Wrist,
                height: 24,
                width: 24,
            },
        ],
    }
}

/// cpu_small on the tiny layout.
pub fn tiny_cfg(variant: Variant) -> PolicyConfig {
    PolicyConfig::cpu_small(tiny_spec(), variant)
}

/// The paper's network from Stellar's `paper` preset (the one place its values are written),
/// for `variant` on `data`; TS-Stellar takes 2 task-encoder layers, as the preset says.
pub fn paper_cfg(data: DataSpec, variant: Variant) -> PolicyConfig {
    let text = include_str!("../../../../pipeline/presets/paper.toml");
    let table: toml::Table = text.parse().expect("the paper preset parses");
    let mut network: NetworkConfig = table["model"]
        .clone()
        .try_into()
        .expect("the paper preset's [model] is a NetworkConfig");
    if variant == Variant::TsStellar {
        network.vae.task_encoder_layers = 2;
    }
    let mut cfg = PolicyConfig::new(network, data, variant);
    cfg.device = DeviceSpec::Auto;
    cfg
}

/// Random observation of batch size `b` for `cfg`.
pub fn random_obs(cfg: &PolicyConfig, b: i64) -> Observation {
    let opts = (Kind::Float, tch::Device::Cpu);
    let images: BTreeMap<String, Tensor> = cfg
        .data
        .cameras
        .iter()
        .map(|c| {
            (
                c.name.clone(),
                Tensor::rand([b, 3, c.height, c.width], opts),
            )
        })
        .collect();
    Observation {
        images,
        proprio: Tensor::randn([b, cfg.data.proprio_dim], opts),
        lang: Tensor::randn([b, cfg.text.dim], opts),
    }
}

/// Random batch with actions in [-1, 1].
pub fn random_batch(cfg: &PolicyConfig, b: i64) -> Batch {
    let obs = random_obs(cfg, b);
    let actions = Tensor::rand(
        [b, cfg.chunk, cfg.data.action_dim],
        (Kind::Float, tch::Device::Cpu),
    ) * 2.0
        - 1.0;
    Batch { obs, actions }
}

/// A copy of an observation sharing no storage.
pub fn copy_obs(o: &Observation) -> Observation {
    Observation {
        images: o
            .images
            .iter()
            .map(|(k, v)| (k.clone(), v.copy()))
            .collect(),
        proprio: o.proprio.copy(),
        lang: o.lang.copy(),
    }
}

/// Max absolute difference of two tensors.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}
