//! Step times of the paper preset's policy (`pipeline/presets/paper.toml`, T-Stellar) on a
//! LIBERO-layout dataset as LeRobot's LIBERO datasets hold it: 7-d actions, the 8-d state, the
//! `image` and `wrist_image` cameras at 128x128. Times one action chunk of inference (batch 1,
//! the preset's DDIM steps) and one training step (forward, loss, backward, AdamW) at a small
//! batch, on the CPU (or the preset's device with `auto`), to estimate a full LIBERO-long run
//! (docs/LIBERO.md).
//!
//! Data: none (random tensors of the dataset's shapes).
//!
//! Run: `cargo run --release -p stellar --example bench_libero_paper -- [batch=8] [steps=3] [device=cpu]`

use std::time::Instant;

use stellar::config::StellarConfig;
use stellar_policy::{
    Batch, CameraConfig, CameraKind, DataSpec, DeviceSpec, Observation, Policy, PolicyConfig,
    StellarPolicy, Variant,
};
use tch::{Kind, Tensor, nn, nn::OptimizerConfig};

fn obs(cfg: &PolicyConfig, b: i64, dev: tch::Device) -> Observation {
    let o = (Kind::Float, dev);
    Observation {
        images: cfg
            .data
            .cameras
            .iter()
            .map(|c| (c.name.clone(), Tensor::rand([b, 3, c.height, c.width], o)))
            .collect(),
        proprio: Tensor::randn([b, cfg.data.proprio_dim], o),
        lang: Tensor::randn([b, cfg.network.text.dim], o),
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let batch: i64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(8);
    let steps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let device = match args.get(3).map(String::as_str) {
        None | Some("cpu") => DeviceSpec::Cpu,
        Some("auto") => DeviceSpec::Auto,
        Some(other) => anyhow::bail!("device {other:?}: cpu or auto"),
    };
    let preset = StellarConfig::preset("paper")?;
    let camera = |name: &str, kind| CameraConfig {
        name: name.into(),
        kind,
        height: 128,
        width: 128,
    };
    let data = DataSpec {
        action_dim: 7,
        proprio_dim: 8,
        cameras: vec![
            camera("image", CameraKind::Static),
            camera("wrist_image", CameraKind::Wrist),
        ],
    };
    let mut cfg = PolicyConfig::new(preset.model.clone(), data, Variant::TStellar);
    cfg.device = device;
    let threads = tch::get_num_threads();
    let mut policy = StellarPolicy::new(cfg.clone())?;
    let dev = policy.device();
    println!(
        "paper preset, T-Stellar, LIBERO layout (2 cameras 128x128, 8-d state): {} parameters, \
         {dev:?}, {threads} torch threads",
        policy.num_parameters()
    );
    policy.set_training(false);
    let o = obs(&cfg, 1, dev);
    let _ = policy.predict_action_chunk(&o)?;
    let t = Instant::now();
    for _ in 0..steps {
        let _ = policy.predict_action_chunk(&o)?;
    }
    let infer = t.elapsed().as_secs_f64() / steps as f64;
    println!(
        "inference, batch 1: {:.1} ms per chunk of {} actions",
        infer * 1e3,
        cfg.network.chunk
    );
    let mut opt = nn::AdamW {
        wd: preset.train.weight_decay,
        ..Default::default()
    }
    .build(policy.var_store(), preset.train.lr)?;
    let b = Batch {
        obs: obs(&cfg, batch, dev),
        actions: Tensor::rand([batch, cfg.network.chunk, 7], (Kind::Float, dev)) * 2.0 - 1.0,
    };
    policy.set_training(true);
    let (loss, _) = policy.forward(&b)?;
    opt.backward_step(&loss);
    let t = Instant::now();
    for _ in 0..steps {
        let (loss, _) = policy.forward(&b)?;
        opt.backward_step(&loss);
    }
    let train = t.elapsed().as_secs_f64() / steps as f64;
    println!(
        "training step, batch {batch}: {:.2} s ({:.1} ms per sample; the preset's batch {} \
         scaled linearly: {:.1} s)",
        train,
        train * 1e3 / batch as f64,
        preset.train.schedule.batch_size,
        train * preset.train.schedule.batch_size as f64 / batch as f64
    );
    Ok(())
}
