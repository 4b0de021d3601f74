//! Stellar's AdamW against libtorch's (through tch) and across a save and a load.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use stellar_trainer::{AdamW, AdamWConfig};
use tch::nn::{self, Module, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

fn net(vs: &VarStore) -> nn::Sequential {
    let root = vs.root();
    // A variable the loss never reaches: AdamW must leave it alone (no decay, no moments), as
    // libtorch's does for a parameter without a gradient.
    let _ = root.randn("unused", &[4], 0.0, 1.0);
    nn::seq()
        .add(nn::linear(&root / "a", 6, 16, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(&root / "b", 16, 3, Default::default()))
}

fn loss(model: &impl Module, step: i64) -> Tensor {
    let x = Tensor::arange(48, (Kind::Float, Device::Cpu))
        .reshape([8, 6])
        .sin()
        * (1.0 + step as f64 * 0.01);
    let y = x.narrow(1, 0, 3).cos();
    (model.forward(&x) - y).square().mean(Kind::Float)
}

fn params(vs: &VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(n, t)| (n, t.detach().copy()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn copy_params(from: &VarStore, to: &mut VarStore) {
    to.copy(from).unwrap();
}

fn ours_steps(vs: &VarStore, model: &impl Module, opt: &mut AdamW, steps: std::ops::Range<i64>) {
    for step in steps {
        opt.backward_step(&loss(model, step), 0.5).unwrap();
    }
    let _ = vs;
}

#[test]
fn matches_libtorch_adamw_to_rounding() {
    tch::manual_seed(3);
    let vs_ref = VarStore::new(Device::Cpu);
    let model_ref = net(&vs_ref);
    let mut vs = VarStore::new(Device::Cpu);
    let model = net(&vs);
    copy_params(&vs_ref, &mut vs);
    let (lr, wd) = (3e-3, 0.05);
    let mut reference = nn::AdamW::default().build(&vs_ref, lr).unwrap();
    reference.set_weight_decay(wd);
    let mut ours = AdamW::new(&vs, AdamWConfig::new(lr, wd));
    for step in 0..200 {
        let l = loss(&model_ref, step);
        reference.zero_grad();
        l.backward();
        reference.clip_grad_norm(0.5);
        reference.step();
        ours_steps(&vs, &model, &mut ours, step..step + 1);
    }
    assert_eq!(ours.step_count(), 200);
    let (a, b) = (params(&vs_ref), params(&vs));
    let mut worst = 0.0f64;
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        let scale = f64::try_from(x.abs().max()).unwrap().max(1e-3);
        let diff = f64::try_from((x - y).abs().max()).unwrap();
        worst = worst.max(diff / scale);
        assert!(
            diff / scale < 2e-5,
            "{name}: max |diff| {diff:e} (scale {scale})"
        );
    }
    // The parameters moved: the comparison is not between two untouched copies.
    let start = {
        tch::manual_seed(3);
        let vs0 = VarStore::new(Device::Cpu);
        let _ = net(&vs0);
        params(&vs0)
    };
    let moved: f64 = a
        .iter()
        .zip(&start)
        .map(|((_, x), (_, y))| f64::try_from((x - y).abs().max()).unwrap())
        .fold(0.0, f64::max);
    assert!(
        moved > 1e-2,
        "training moved the parameters by only {moved}"
    );
    eprintln!("worst relative difference to libtorch's AdamW after 200 steps: {worst:e}");
}

#[test]
fn a_saved_and_loaded_state_continues_bit_for_bit() {
    tch::manual_seed(5);
    let vs = VarStore::new(Device::Cpu);
    let model = net(&vs);
    let mut opt = AdamW::new(&vs, AdamWConfig::new(1e-2, 0.01));
    ours_steps(&vs, &model, &mut opt, 0..20);
    let path = Path::new("optimizer.safetensors");
    let state = opt.state_bytes(path).unwrap();
    let mut vs2 = VarStore::new(Device::Cpu);
    let model2 = net(&vs2);
    copy_params(&vs, &mut vs2);
    ours_steps(&vs, &model, &mut opt, 20..40);

    let mut resumed = AdamW::new(&vs2, AdamWConfig::new(1e-2, 0.01));
    resumed.load_state(&state, path).unwrap();
    assert_eq!(resumed.step_count(), 20);
    ours_steps(&vs2, &model2, &mut resumed, 20..40);
    for ((name, x), (_, y)) in params(&vs).iter().zip(&params(&vs2)) {
        assert!(x.equal(y), "{name} differs after the resume");
    }

    // A fresh optimiser (zero moments, step 0) does not continue the same way: the state
    // matters, so the equality above is not vacuous.
    let mut vs3 = VarStore::new(Device::Cpu);
    let model3 = net(&vs3);
    copy_params(&vs2, &mut vs3);
    let mut fresh = AdamW::new(&vs3, AdamWConfig::new(1e-2, 0.01));
    ours_steps(&vs3, &model3, &mut fresh, 40..41);
    ours_steps(&vs2, &model2, &mut resumed, 40..41);
    let differs = params(&vs2)
        .iter()
        .zip(&params(&vs3))
        .any(|((_, x), (_, y))| !x.equal(y));
    assert!(differs);
}

#[test]
fn a_state_of_another_network_is_refused_naming_the_file() {
    let vs = VarStore::new(Device::Cpu);
    let _ = net(&vs);
    let opt = AdamW::new(&vs, AdamWConfig::new(1e-3, 0.0));
    let state = opt.state_bytes(Path::new("a.safetensors")).unwrap();
    let other = VarStore::new(Device::Cpu);
    let _ = nn::linear(other.root() / "a", 6, 16, Default::default());
    let mut small = AdamW::new(&other, AdamWConfig::new(1e-3, 0.0));
    let err = small
        .load_state(&state, Path::new("ckpt/optimizer.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("ckpt/optimizer.safetensors"), "{err}");
    assert!(err.contains("trainable variables"), "{err}");
    let err = small
        .load_state(b"not a file", Path::new("ckpt/optimizer.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("ckpt/optimizer.safetensors"), "{err}");
}
