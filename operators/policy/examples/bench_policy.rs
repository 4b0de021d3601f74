//! Benchmark of the `cpu_small` T-Stellar policy on this machine: training step time
//! (forward, L_total, backward, AdamW) at batch 32 and 128, inference latency per action chunk
//! (10 DDIM steps, batch 1), the knowledge token's share of it, and the same network's
//! training step in PyTorch eager (scripts/python/bench_policy_torch.py, run right after on
//! the same CPU with the same thread count) as a ratio tch / PyTorch.
//!
//! Data: none (random tensors). Layout: LIBERO-like, 7-d actions, 9-d proprio, a 64x64
//! static and a 64x64 wrist camera; an 8-component knowledge prior.
//!
//! Run: `source scripts/env.sh && cargo run --release -p stellar-policy --example bench_policy [threads] [steps]`
//! (needs the project venv for the PyTorch column; without it that column is skipped).
//! Defaults: 1 thread (on the shared 2-core machine 2 OpenMP threads were 2-3x slower under
//! contention), 10 timed steps, 2 alternating rounds.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result};
use stellar_policy::{
    CameraConfig, CameraKind, DataSpec, KnowledgeSnapshotTensors, Observation, Policy,
    PolicyConfig, StellarPolicy, Variant,
};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

fn spec() -> DataSpec {
    DataSpec {
        action_dim: 7,
        proprio_dim: 9,
        cameras: vec![
            CameraConfig {
                name: "agentview".into(),
                kind: CameraKind::Static,
                height: 64,
                width: 64,
            },
            CameraConfig {
                name: "wrist".into(),
                kind: CameraKind::Wrist,
                height: 64,
                width: 64,
            },
        ],
    }
}

fn obs(cfg: &PolicyConfig, b: i64, dev: Device) -> Observation {
    let o = (Kind::Float, dev);
    Observation {
        images: cfg
            .data
            .cameras
            .iter()
            .map(|c| (c.name.clone(), Tensor::rand([b, 3, c.height, c.width], o)))
            .collect(),
        proprio: Tensor::randn([b, cfg.data.proprio_dim], o),
        lang: Tensor::randn([b, cfg.text.dim], o),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_ms(n: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut v = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        f()?;
        v.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(v))
}

/// Median training-step time of the tch policy per batch size.
fn tch_train_ms(
    policy: &mut StellarPolicy,
    cfg: &PolicyConfig,
    steps: usize,
) -> Result<Vec<(i64, f64)>> {
    let dev = policy.device();
    let mut opt = nn::AdamW {
        wd: 0.05,
        ..Default::default()
    }
    .build(policy.var_store(), 1e-4)?;
    let mut out = Vec::new();
    for b in [32i64, 128] {
        let batch = stellar_policy::Batch {
            obs: obs(cfg, b, dev),
            actions: Tensor::rand([b, cfg.chunk, cfg.data.action_dim], (Kind::Float, dev)) * 2.0
                - 1.0,
        };
        policy.set_training(true);
        let mut step = || -> Result<()> {
            let (loss, _) = policy.forward(&batch)?;
            opt.backward_step(&loss);
            Ok(())
        };
        for _ in 0..3 {
            step()?;
        }
        out.push((b, time_ms(steps, step)?));
    }
    Ok(out)
}

/// Median training-step time of the PyTorch eager twin per batch size, and its parameter count.
fn torch_train_ms(
    python: &Path,
    cfg: &PolicyConfig,
    threads: i32,
    steps: usize,
    k: usize,
) -> Result<(Vec<(i64, f64)>, i64)> {
    let dir = tempfile::tempdir()?;
    let cfg_path = dir.path().join("policy.json");
    std::fs::write(&cfg_path, serde_json::to_string(cfg)?)?;
    let script = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("../../scripts/python/bench_policy_torch.py");
    let out = Command::new(python)
        .arg(&script)
        .arg(&cfg_path)
        .args([
            "--threads",
            &threads.to_string(),
            "--steps",
            &steps.to_string(),
            "--prior-k",
            &k.to_string(),
        ])
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut res = Vec::new();
    let mut params = 0;
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let r: serde_json::Value = serde_json::from_str(line)?;
        res.push((
            r["batch"].as_i64().context("batch")?,
            r["step_ms"].as_f64().context("step_ms")?,
        ));
        params = r["params"].as_i64().context("params")?;
    }
    Ok((res, params))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let threads: i32 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let steps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let rounds: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(2);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "load average at start: {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    tch::set_num_threads(threads);
    tch::manual_seed(0);
    let cfg = PolicyConfig::cpu_small(spec(), Variant::TStellar);
    let mut policy = StellarPolicy::new(cfg.clone())?;
    let dev = policy.device();
    let k = 8usize;
    let d = cfg.vae.latent_dim;
    let means: Vec<f64> = (0..k * d as usize)
        .map(|i| ((i * 37) % 11) as f64 / 5.0 - 1.0)
        .collect();
    policy.set_task_prior(Box::new(KnowledgeSnapshotTensors::new(
        &vec![1.0; k],
        &means,
        &vec![0.5; k * d as usize],
        d,
        dev,
    )?))?;
    println!(
        "cpu_small T-Stellar on {dev:?}, {threads} threads: {} parameters",
        policy.num_parameters()
    );

    policy.set_training(false);
    let o = obs(&cfg, 1, dev);
    for _ in 0..3 {
        let _ = policy.predict_action_chunk(&o)?;
    }
    let n = 5 * steps;
    let total = time_ms(n, || {
        policy
            .predict_action_chunk(&o)
            .map(|_| ())
            .context("predict")
    })?;
    let emb = tch::no_grad(|| policy.embed(&o))?;
    let latent_and_token = time_ms(n, || {
        tch::no_grad(|| {
            let v = policy.encode_latent(&emb, false).context("latent")?;
            let _ = policy.knowledge_token(&v).context("token")?;
            Ok(())
        })
    })?;
    let v = tch::no_grad(|| policy.encode_latent(&emb, false)).context("latent")?;
    let token_only = time_ms(n, || {
        tch::no_grad(|| policy.knowledge_token(&v).map(|_| ()).context("token"))
    })?;
    println!(
        "inference   batch   1: {total:8.3} ms per action chunk ({} DDIM steps)",
        cfg.edm.sampling_steps
    );
    println!(
        "knowledge token: {latent_and_token:.3} ms with the VAE encoder ({:.1}% of inference), {token_only:.3} ms for f_R, f_S and the projection alone ({:.1}%)  [paper: 0.10 of 27.2 ms, 0.4%]",
        100.0 * latent_and_token / total,
        100.0 * token_only / total
    );

    // Training: tch and the PyTorch eager twin alternate `rounds` times, so both see the same
    // machine load; each side reports its best round.
    let venv = std::env::var_os("STELLAR_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/stellar/venv")
        });
    let python = venv.join("bin/python");
    let have_python = python.is_file();
    let mut best_tch: Vec<(i64, f64)> = Vec::new();
    let mut best_py: Vec<(i64, f64)> = Vec::new();
    let keep_min = |best: &mut Vec<(i64, f64)>, new: Vec<(i64, f64)>| {
        for (b, ms) in new {
            match best.iter_mut().find(|(bb, _)| *bb == b) {
                Some(e) => e.1 = e.1.min(ms),
                None => best.push((b, ms)),
            }
        }
    };
    for _ in 0..rounds {
        let t = tch_train_ms(&mut policy, &cfg, steps)?;
        keep_min(&mut best_tch, t);
        if have_python {
            let (p, params) = torch_train_ms(&python, &cfg, threads, steps, k)?;
            anyhow::ensure!(
                params == policy.num_parameters(),
                "PyTorch twin has {params} parameters, tch {}",
                policy.num_parameters()
            );
            keep_min(&mut best_py, p);
        }
    }
    for (b, ms) in &best_tch {
        match best_py.iter().find(|(bb, _)| bb == b) {
            Some((_, py)) => println!(
                "train step  batch {b:>3}: tch {ms:8.2} ms | PyTorch eager {py:8.2} ms | ratio tch/PyTorch {:.2}",
                ms / py
            ),
            None => println!(
                "train step  batch {b:>3}: tch {ms:8.2} ms | PyTorch eager skipped (no {})",
                python.display()
            ),
        }
    }
    Ok(())
}
