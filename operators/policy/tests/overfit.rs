//! A tiny policy overfits a few demonstration chunks: near-zero denoising error, and the
//! DDIM-sampled chunks land close to the demonstrations.
mod common;

use stellar_policy::{Batch, Policy, StellarPolicy, Variant};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

#[test]
fn tiny_policy_overfits_four_demonstrations() {
    tch::manual_seed(7);
    // One intra-op thread: robust when the 2-core machine is shared (spinning OpenMP threads under
    // contention cost far more than they gain on this small model).
    tch::set_num_threads(1);
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    cfg.transformer.layers = 2;
    let mut p = StellarPolicy::new(cfg.clone()).expect("builds");
    let n = 4;
    let obs = common::random_obs(&cfg, n);
    // Smooth, distinct trajectories in [-0.8, 0.8].
    let t = Tensor::linspace(0.0, 1.0, cfg.chunk, (Kind::Float, Device::Cpu)).view([1, -1, 1]);
    let phase = Tensor::arange(n * cfg.data.action_dim, (Kind::Float, Device::Cpu)).view([
        n,
        1,
        cfg.data.action_dim,
    ]);
    let actions = ((&t * 3.0 + &phase * 0.7).sin() * 0.8).to_kind(Kind::Float);
    let batch = Batch {
        obs: common::copy_obs(&obs),
        actions: actions.copy(),
    };
    let mut opt = nn::Adam::default()
        .build(p.var_store(), 2e-3)
        .expect("optimiser");
    let mut last = 0.0;
    for step in 0..2000 {
        // A short decay at the end settles the noisy (sampled sigma, z, routing) objective.
        if step == 1400 {
            opt.set_lr(5e-4);
        }
        if step == 1800 {
            opt.set_lr(1e-4);
        }
        let (loss, d) = p.forward(&batch).expect("forward");
        opt.backward_step(&loss);
        last = d.sm;
        if step % 400 == 0 {
            println!("step {step}: {d:?}");
        }
    }
    p.set_training(false);
    // Denoising error |D(a + s eps, s) - a|^2 relative to the actions' second moment, over a
    // grid of noise levels from the training range.
    let a2 = actions.square().mean(Kind::Float).double_value(&[]);
    let (cond, _) = tch::no_grad(|| p.conditioning(&obs, false)).expect("conditioning");
    let mut worst = 0.0f64;
    for s in [0.01, 0.1, 0.5, 1.0, 3.0] {
        let sigma = Tensor::full([n], s, (Kind::Float, Device::Cpu));
        let x = &actions + actions.randn_like() * s;
        let (d, _) = tch::no_grad(|| p.head().denoise(&x, &sigma, &cond, false));
        let rel = (d - &actions).square().mean(Kind::Float).double_value(&[]) / a2;
        println!("sigma {s}: relative denoising error {rel:.2e}");
        worst = worst.max(rel);
    }
    assert!(worst < 0.04, "denoising error {worst} (last L_SM {last})");
    let sampled = p.predict_action_chunk(&obs).expect("samples");
    let mae = (&sampled - &actions)
        .abs()
        .mean(Kind::Float)
        .double_value(&[]);
    println!("sampled chunk MAE {mae:.4}");
    assert!(
        mae < 0.06,
        "sampled actions are {mae} from the demonstrations"
    );
}
