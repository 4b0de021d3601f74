//! Normalisation from the data seen so far, and the weights' moving average: statistics
//! against direct f64 computation, the Chan merge against a one-shot fit, the EMA against its
//! recurrence, the evaluation-mode swap, and checkpoints that keep both weight sets by name.
#![allow(clippy::unwrap_used)]
mod common;

use stellar_policy::normalize::MIN_STD;
use stellar_policy::{Policy, StellarPolicy, Variant, checkpoint};
use tch::{Kind, Tensor};

fn var(p: &StellarPolicy, name: &str) -> Tensor {
    p.var_store().variables()[name].shallow_clone()
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

/// Mean and population standard deviation per column, in f64.
fn column_stats(rows: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = rows.len() as f64;
    let d = rows[0].len();
    let mean: Vec<f64> = (0..d)
        .map(|j| rows.iter().map(|r| r[j]).sum::<f64>() / n)
        .collect();
    let std = (0..d)
        .map(|j| (rows.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n).sqrt())
        .collect();
    (mean, std)
}

fn tensor(rows: &[Vec<f64>]) -> Tensor {
    let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
    Tensor::from_slice(&flat).view([rows.len() as i64, rows[0].len() as i64])
}

#[test]
fn statistics_merge_task_by_task_to_those_of_all_the_data() {
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    cfg.normalize.state = true;
    cfg.normalize.actions = true;
    let mut p = StellarPolicy::new(cfg.clone()).unwrap();
    let (pd, ad) = (cfg.data.proprio_dim as usize, cfg.data.action_dim as usize);
    // Two "tasks" with different means and spreads; the last state dimension never varies.
    let make = |n: usize, offset: f64, spread: f64, dim: usize| -> Vec<Vec<f64>> {
        (0..n)
            .map(|i| {
                (0..dim)
                    .map(|j| {
                        if j + 1 == dim && dim == pd {
                            0.25
                        } else {
                            offset + spread * (((i * 7 + j * 3) % 11) as f64 - 5.0) / 5.0
                        }
                    })
                    .collect()
            })
            .collect()
    };
    let (s1, a1) = (make(40, 0.5, 0.2, pd), make(40, -0.3, 0.5, ad));
    let (s2, a2) = (make(25, -1.0, 0.05, pd), make(25, 0.4, 0.1, ad));
    p.observe_normalization(&tensor(&s1), &tensor(&a1)).unwrap();
    let (m1, sd1) = column_stats(&s1);
    let shift = values(&var(&p, "normalize.state.shift"));
    for (a, b) in shift.iter().zip(&m1) {
        assert!((a - b).abs() < 1e-6, "task 1 state mean {a} vs {b}");
    }
    p.observe_normalization(&tensor(&s2), &tensor(&a2)).unwrap();
    let all_s: Vec<Vec<f64>> = s1.iter().chain(&s2).cloned().collect();
    let all_a: Vec<Vec<f64>> = a1.iter().chain(&a2).cloned().collect();
    let (ms, ss) = column_stats(&all_s);
    let (ma, sa) = column_stats(&all_a);
    let state_shift = values(&var(&p, "normalize.state.shift"));
    let state_scale = values(&var(&p, "normalize.state.scale"));
    for j in 0..pd {
        assert!((state_shift[j] - ms[j]).abs() < 1e-5, "state mean {j}");
        let want = if ss[j] < MIN_STD { 1.0 } else { ss[j] };
        assert!(
            (state_scale[j] - want).abs() < 1e-5 * want.max(1.0),
            "state scale {j}: {} vs {want}",
            state_scale[j]
        );
    }
    assert_eq!(
        state_scale[pd - 1],
        1.0,
        "a constant dimension is not scaled"
    );
    let sigma_data = cfg.edm.sigma_data;
    let action_shift = values(&var(&p, "normalize.actions.shift"));
    let action_scale = values(&var(&p, "normalize.actions.scale"));
    for j in 0..ad {
        assert!((action_shift[j] - ma[j]).abs() < 1e-5);
        assert!(
            (action_scale[j] - sa[j] / sigma_data).abs() < 1e-5,
            "action scale {j}"
        );
    }
    assert!(
        sd1.iter().zip(&ss).any(|(a, b)| (a - b).abs() > 1e-2),
        "stats moved"
    );
    // Sampled chunks come back in the data's units: the denoiser's output is mapped back.
    p.set_training(false);
    let obs = common::random_obs(&cfg, 2);
    let chunk = p.predict_action_chunk(&obs).unwrap();
    assert_eq!(chunk.size(), [2, cfg.chunk, cfg.data.action_dim]);
    // A wrong width is refused with the field's name.
    let err = p
        .observe_normalization(
            &Tensor::zeros([3, 2], (Kind::Float, tch::Device::Cpu)),
            &tensor(&a1),
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("normalize.state"), "{err}");
}

#[test]
fn moving_average_follows_its_recurrence_and_evaluation_uses_it() {
    tch::manual_seed(3);
    let mut cfg = common::tiny_cfg(Variant::Er);
    cfg.ema_decay = 0.9;
    let mut p = StellarPolicy::new(cfg.clone()).unwrap();
    let name = "head.action_out.weight";
    let names: Vec<String> = p.var_store().variables().into_keys().collect();
    let name = names
        .iter()
        .find(|n| !n.starts_with("ema.") && n.ends_with("weight"))
        .map_or(name, |n| n.as_str())
        .to_string();
    let shadow = format!("ema.{name}");
    let w0 = values(&var(&p, &name));
    assert_eq!(values(&var(&p, &shadow)), w0, "shadows start as copies");
    // Move the weight by hand, then update at steps 0 and 1000: decays min(0.9, 1/10) and
    // min(0.9, 1001/1010) = 0.9.
    let bump = |p: &StellarPolicy, by: f64| {
        tch::no_grad(|| {
            let _ = var(p, &name).g_add_scalar_(by);
        })
    };
    bump(&p, 1.0);
    p.update_ema(0);
    let d0 = (1.0f64 / 10.0).min(0.9);
    let after0: Vec<f64> = w0.iter().map(|w| d0 * w + (1.0 - d0) * (w + 1.0)).collect();
    bump(&p, 1.0);
    p.update_ema(1000);
    let after1000: Vec<f64> = after0
        .iter()
        .zip(&w0)
        .map(|(e, w)| 0.9 * e + 0.1 * (w + 2.0))
        .collect();
    for (a, b) in values(&var(&p, &shadow)).iter().zip(&after1000) {
        assert!((a - b).abs() < 1e-5, "shadow {a} vs recurrence {b}");
    }
    let trained = values(&var(&p, &name));
    // Evaluation mode puts the average in place; training mode restores the weights.
    p.set_training(false);
    for (a, b) in values(&var(&p, &name)).iter().zip(&after1000) {
        assert!((a - b).abs() < 1e-5);
    }
    // A checkpoint written in evaluation mode holds the trained weights under their names.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ema.safetensors");
    checkpoint::save(&p, &path).unwrap();
    let q = checkpoint::load(&path, None).unwrap();
    assert!(!q.is_training());
    assert_eq!(
        values(&var(&q, &name)),
        values(&var(&p, &name)),
        "loaded in eval mode"
    );
    let obs = common::random_obs(&cfg, 2);
    // Explicit noise: the tests of this file run in parallel threads and torch's generator
    // is global.
    let noise = Tensor::randn(
        [2, cfg.chunk, cfg.data.action_dim],
        (Kind::Float, tch::Device::Cpu),
    );
    let a = p.predict_action_chunk_from(&obs, &noise).unwrap();
    let b = q.predict_action_chunk_from(&obs, &noise).unwrap();
    assert!(
        a.equal(&b),
        "the reloaded policy acts with the same averaged weights"
    );
    p.set_training(true);
    assert_eq!(values(&var(&p, &name)), trained);
    let mut q = q;
    q.set_training(true);
    assert_eq!(
        values(&var(&q, &name)),
        trained,
        "the trained weights survive a round trip"
    );
}
