//! Training-step cost of each method against ER's, timed in one process: the `cw10-cpu`
//! network (state only: 39-d proprio, 4-d actions, batch 64), AdamW, one torch thread. For
//! T-Stellar it also splits the forward pass into its parts (embedding, VAE with the mixture
//! KL, knowledge token, denoising head) so the overhead can be traced to one of them.
//!
//! Run: `source scripts/env.sh && cargo run -p stellar-policy --example bench_variants [steps] [rounds]`
//! (defaults 30 timed steps, 3 rounds alternating the variants so load on the machine falls
//! on all of them alike). Prints a table of median milliseconds per step and the ratio to ER.

use std::time::Instant;

use anyhow::Result;
use stellar_policy::{
    Batch, DataSpec, KnowledgeSnapshotTensors, NetworkConfig, Observation, Policy, PolicyConfig,
    StellarPolicy, Variant,
};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

const BATCH: i64 = 64;
const COMPONENTS: usize = 8;

fn network() -> Result<NetworkConfig> {
    let text = include_str!("../../../pipeline/presets/cw10-cpu.toml");
    let table: toml::Table = text.parse()?;
    Ok(table["model"].clone().try_into()?)
}

fn config(variant: Variant) -> Result<PolicyConfig> {
    let data = DataSpec {
        action_dim: 4,
        proprio_dim: 39,
        cameras: Vec::new(),
    };
    Ok(PolicyConfig::new(network()?, data, variant))
}

fn batch(cfg: &PolicyConfig) -> Batch {
    let o = (Kind::Float, Device::Cpu);
    Batch {
        obs: Observation {
            images: Default::default(),
            proprio: Tensor::randn([BATCH, cfg.data.proprio_dim], o),
            lang: Tensor::randn([BATCH, cfg.text.dim], o),
        },
        actions: Tensor::rand([BATCH, cfg.chunk, cfg.data.action_dim], o) * 2.0 - 1.0,
    }
}

fn prior(d: usize) -> Result<KnowledgeSnapshotTensors> {
    let weights = vec![1.0 / COMPONENTS as f64; COMPONENTS];
    let means: Vec<f64> = (0..COMPONENTS * d)
        .map(|i| ((i * 7) % 5) as f64 - 2.0)
        .collect();
    let variances = vec![0.5; COMPONENTS * d];
    Ok(KnowledgeSnapshotTensors::new(
        &weights,
        &means,
        &variances,
        d as i64,
        Device::Cpu,
    )?)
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

struct Bench {
    variant: Variant,
    policy: StellarPolicy,
    opt: nn::Optimizer,
    batch: Batch,
}

impl Bench {
    fn new(variant: Variant) -> Result<Self> {
        let cfg = config(variant)?;
        let mut policy = StellarPolicy::new(cfg.clone())?;
        if matches!(variant, Variant::TStellar | Variant::TsStellar) {
            policy.set_task_prior(Box::new(prior(cfg.vae.latent_dim as usize)?))?;
        }
        if variant == Variant::TsStellar {
            policy.set_skill_prior(Box::new(prior(cfg.vae.latent_dim as usize)?))?;
        }
        let opt = nn::AdamW {
            wd: 0.05,
            ..Default::default()
        }
        .build(policy.var_store(), 1e-3)?;
        Ok(Self {
            variant,
            batch: batch(&cfg),
            policy,
            opt,
        })
    }

    fn step_ms(&mut self, steps: usize) -> Result<f64> {
        let (policy, opt, batch) = (&self.policy, &mut self.opt, &self.batch);
        let mut step = || -> Result<()> {
            let (loss, _) = policy.forward(batch)?;
            opt.backward_step_clip_norm(&loss, 1.0);
            Ok(())
        };
        step()?;
        time_ms(steps, step)
    }

    /// Forward-only times of the parts: embedding, VAE, knowledge token, head losses.
    fn parts_ms(&self, steps: usize) -> Result<[f64; 4]> {
        let p = &self.policy;
        let obs = &self.batch.obs;
        let embed = time_ms(steps, || {
            p.embed(obs)?;
            Ok(())
        })?;
        let e = p.embed(obs)?;
        let vae = time_ms(steps, || {
            let _ = p.encode_latent(&e, true);
            Ok(())
        })?;
        let v = p.encode_latent(&e, true);
        let know = time_ms(steps, || {
            if let Some(v) = &v {
                let _ = p.knowledge_token(v);
            }
            Ok(())
        })?;
        let (cond, _) = p.conditioning(obs, true)?;
        let actions = &self.batch.actions;
        let head = time_ms(steps, || {
            let _ = p.head().losses(actions, &cond, true);
            Ok(())
        })?;
        Ok([embed, vae, know, head])
    }
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let steps: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(30);
    let rounds: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let variants = [
        Variant::Er,
        Variant::WoKs,
        Variant::TStellar,
        Variant::TsStellar,
    ];
    let mut benches: Vec<Bench> = variants
        .iter()
        .map(|&v| Bench::new(v))
        .collect::<Result<_>>()?;
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); benches.len()];
    for _ in 0..rounds {
        for (b, t) in benches.iter_mut().zip(&mut times) {
            t.push(b.step_ms(steps)?);
        }
    }
    let er = median(times[0].clone());
    println!(
        "training step, cw10-cpu network, batch {BATCH}, 1 thread ({rounds} rounds x {steps} steps)"
    );
    println!("| method | ms / step | x ER |");
    println!("|---|---|---|");
    for (b, t) in benches.iter().zip(&times) {
        let ms = median(t.clone());
        println!("| {:?} | {ms:.2} | {:.2} |", b.variant, ms / er);
    }
    println!();
    println!("forward parts (ms, no backward): embed | VAE + KL | knowledge token | head losses");
    for b in &benches {
        let [e, v, k, h] = b.parts_ms(steps)?;
        println!("| {:?} | {e:.2} | {v:.2} | {k:.2} | {h:.2} |", b.variant);
    }
    Ok(())
}
