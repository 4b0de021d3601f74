//! SeqLoRA's adapters against an explicit LoRA module trained by autograd, and across a save
//! and a load.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use stellar_trainer::{AdamW, AdamWConfig, LoraAdapters, LoraConfig, adapted_weights};
use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

/// Torch's generator is global to the process and the tests run on threads of one process:
/// each test holds this while it seeds and draws.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|p| p.into_inner())
}

const IN: i64 = 6;
const HIDDEN: i64 = 9;
const OUT: i64 = 4;

fn net(vs: &VarStore) -> nn::Sequential {
    let root = vs.root();
    nn::seq()
        .add(nn::linear(&root / "a", IN, HIDDEN, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::layer_norm(
            &root / "norm",
            vec![HIDDEN],
            Default::default(),
        ))
        .add(nn::linear(&root / "b", HIDDEN, OUT, Default::default()))
}

fn batch(step: i64) -> (Tensor, Tensor) {
    let x = Tensor::arange(8 * IN, (Kind::Float, Device::Cpu))
        .reshape([8, IN])
        .sin()
        * (1.0 + step as f64 * 0.05);
    let y = x.narrow(1, 0, OUT).cos();
    (x, y)
}

fn weight(vs: &VarStore, name: &str) -> Tensor {
    vs.variables()[name].detach().copy()
}

fn adamw() -> AdamWConfig {
    AdamWConfig::new(1e-2, 0.05)
}

fn cfg() -> LoraConfig {
    LoraConfig {
        rank: 2,
        alpha: 4.0,
    }
}

#[test]
fn adapts_exactly_the_linear_weights() {
    let _rng = serial();
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let _net = net(&vs);
    let names: Vec<String> = adapted_weights(&vs).into_iter().map(|(n, _)| n).collect();
    // Not the layer norm's 1-D weight, not the biases.
    assert_eq!(names, ["a.weight", "b.weight"]);
}

/// One layer by hand: `y = x (W0 + s B A)^T + bias`, A and B leaves trained by autograd
/// through Stellar's AdamW; the adapters' chain-rule gradients must give the same weights.
#[test]
fn steps_equal_an_explicit_lora_module() {
    let _rng = serial();
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let model = net(&vs);
    let w0 = [weight(&vs, "a.weight"), weight(&vs, "b.weight")];
    let biases = [weight(&vs, "a.bias"), weight(&vs, "b.bias")];
    let norm = weight(&vs, "norm.weight");
    let mut lora = LoraAdapters::new(&vs, cfg(), adamw(), 42);
    assert_eq!(lora.len(), 2);

    // The reference: the same A (the same seed, the same draws in the same order), B = 0.
    tch::manual_seed(42);
    let bound = |inp: i64| 1.0 / (inp as f64).sqrt();
    let a_ref = [
        Tensor::empty([2, IN], (Kind::Float, Device::Cpu)).uniform_(-bound(IN), bound(IN)),
        Tensor::empty([2, HIDDEN], (Kind::Float, Device::Cpu))
            .uniform_(-bound(HIDDEN), bound(HIDDEN)),
    ]
    .map(|a| a.set_requires_grad(true));
    let b_ref = [
        Tensor::zeros([HIDDEN, 2], (Kind::Float, Device::Cpu)),
        Tensor::zeros([OUT, 2], (Kind::Float, Device::Cpu)),
    ]
    .map(|b| b.set_requires_grad(true));
    let mut opt = AdamW::over(
        [
            ("a".to_string(), a_ref[0].shallow_clone()),
            ("b".to_string(), b_ref[0].shallow_clone()),
            ("c".to_string(), a_ref[1].shallow_clone()),
            ("d".to_string(), b_ref[1].shallow_clone()),
        ],
        adamw(),
    );
    let s = cfg().scale();
    let norm_bias = weight(&vs, "norm.bias");
    for step in 0..5 {
        let (x, y) = batch(step);
        let loss = (model.forward(&x) - &y).square().mean(Kind::Float);
        lora.backward_step(&loss, 1.0).unwrap();

        let w = |k: usize| &w0[k] + b_ref[k].mm(&a_ref[k]) * s;
        let h = (x.matmul(&w(0).tr()) + &biases[0]).tanh();
        let normed = h.layer_norm([HIDDEN], Some(&norm), Some(&norm_bias), 1e-5, false);
        let out = normed.matmul(&w(1).tr()) + &biases[1];
        let loss_ref = (out - &y).square().mean(Kind::Float);
        opt.backward_step(&loss_ref, 1.0).unwrap();
        for (k, name) in ["a.weight", "b.weight"].iter().enumerate() {
            let diff = f64::try_from((weight(&vs, name) - w(k).detach()).abs().max()).unwrap();
            assert!(diff < 1e-6, "step {step}, {name}: {diff}");
        }
    }
    // Everything but the adapted weights stayed where it was.
    assert!(weight(&vs, "a.bias").equal(&biases[0]));
    assert!(weight(&vs, "b.bias").equal(&biases[1]));
    assert!(weight(&vs, "norm.weight").equal(&norm));
    // And the change of each weight is of rank at most 2.
    for (k, name) in ["a.weight", "b.weight"].iter().enumerate() {
        let delta = weight(&vs, name) - &w0[k];
        let (_, sv, _) = delta.svd(true, false);
        let third = f64::try_from(sv.get(2)).unwrap();
        let first = f64::try_from(sv.get(0)).unwrap();
        assert!(
            first > 1e-4 && third < 1e-5 * first,
            "{name}: {first} {third}"
        );
    }
}

#[test]
fn a_saved_task_continues_bit_for_bit() {
    let _rng = serial();
    let run = |save_after: Option<i64>| -> Tensor {
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let model = net(&vs);
        let mut lora = LoraAdapters::new(&vs, cfg(), adamw(), 7);
        for step in 0..6 {
            if save_after == Some(step) {
                let bytes = lora
                    .state_bytes(Path::new("optimizer.safetensors"))
                    .unwrap();
                // What a resume does: new adapters on the checkpoint's weights, then the state.
                lora = LoraAdapters::new(&vs, cfg(), adamw(), 999);
                lora.load_state(&bytes, Path::new("optimizer.safetensors"))
                    .unwrap();
            }
            let (x, y) = batch(step);
            let loss = (model.forward(&x) - &y).square().mean(Kind::Float);
            lora.backward_step(&loss, 1.0).unwrap();
        }
        weight(&vs, "b.weight")
    };
    let straight = run(None);
    let resumed = run(Some(3));
    let diff = f64::try_from((&resumed - &straight).abs().max()).unwrap();
    assert!(resumed.equal(&straight), "max difference {diff}");
    // A plain AdamW state is not a LoRA state: a clear error, not garbage.
    let vs = VarStore::new(Device::Cpu);
    let _m = net(&vs);
    let plain = AdamW::new(&vs, adamw())
        .state_bytes(Path::new("o.safetensors"))
        .unwrap();
    let mut lora = LoraAdapters::new(&vs, cfg(), adamw(), 0);
    let err = lora
        .load_state(&plain, Path::new("task_1/optimizer.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("task_1/optimizer.safetensors") && err.contains("stellar-lora-v1"),
        "{err}"
    );
}
