//! Output shapes of every variant of cpu_small, and the paper preset built (not trained).
mod common;

use stellar_policy::{DataSpec, Policy, StellarPolicy, Variant};
use tch::{Kind, Tensor};

#[test]
fn cpu_small_shapes_for_every_variant() {
    tch::manual_seed(0);
    for v in [
        Variant::Er,
        Variant::WoVae,
        Variant::WoKs,
        Variant::TStellar,
        Variant::TsStellar,
    ] {
        let cfg = common::tiny_cfg(v);
        let mut p = StellarPolicy::new(cfg.clone()).expect("builds");
        let batch = common::random_batch(&cfg, 3);
        let (loss, d) = p.forward(&batch).expect("forward");
        assert_eq!(loss.size(), Vec::<i64>::new());
        assert!(
            d.total.is_finite() && (d.total - loss.double_value(&[])).abs() < 1e-6,
            "{v:?}: {d:?}"
        );
        assert_eq!(
            d.kl == 0.0 && d.recon_lang == 0.0,
            !v.has_vae_losses(),
            "{v:?}: {d:?}"
        );
        let (cond, _) = p.conditioning(&batch.obs, false).expect("conditioning");
        assert_eq!(cond.obs.size(), [3, cfg.obs_tokens(), cfg.width]);
        assert_eq!(
            cond.know.as_ref().map(|k| k.size()),
            v.has_knowledge().then(|| vec![3, cfg.width])
        );
        let lat = p.latents(&batch.obs, true).expect("latents");
        let want_levels = match v {
            Variant::Er => 0,
            Variant::TsStellar => 2,
            _ => 1,
        };
        assert_eq!(lat.len(), want_levels);
        assert!(lat.iter().all(|z| z.size() == [3, cfg.vae.latent_dim]));
        p.set_training(false);
        let a = p.predict_action_chunk(&batch.obs).expect("predicts");
        assert_eq!(a.size(), [3, cfg.chunk, cfg.data.action_dim]);
        assert!(a.isfinite().all().int64_value(&[]) == 1);
        let first = p.select_action(&batch.obs).expect("action");
        assert_eq!(first.size(), [3, cfg.data.action_dim]);
        p.reset();
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_input() {
    let cfg = common::tiny_cfg(Variant::TStellar);
    let p = StellarPolicy::new(cfg.clone()).expect("builds");
    let mut b = common::random_batch(&cfg, 2);
    b.actions = Tensor::zeros([2, 3, 4], (Kind::Float, tch::Device::Cpu));
    assert!(
        p.forward(&b)
            .expect_err("bad actions")
            .to_string()
            .contains("actions")
    );
    let mut b = common::random_batch(&cfg, 2);
    b.obs.images.remove("wrist");
    assert!(
        p.forward(&b)
            .expect_err("missing camera")
            .to_string()
            .contains("images[wrist]")
    );
    let mut b = common::random_batch(&cfg, 2);
    b.obs.proprio = Tensor::zeros([2, 5], (Kind::Float, tch::Device::Cpu));
    assert!(
        p.forward(&b)
            .expect_err("bad proprio")
            .to_string()
            .contains("proprio")
    );
}

#[test]
fn paper_preset_builds_with_paper_shapes() {
    tch::manual_seed(0);
    for v in [Variant::TStellar, Variant::TsStellar] {
        let mut cfg = common::paper_cfg(DataSpec::libero(), v);
        cfg.device = stellar_policy::DeviceSpec::Cpu;
        let mut p = StellarPolicy::new(cfg.clone()).expect("paper preset builds");
        let n = p.num_parameters();
        println!(
            "paper preset {v:?}: {n} parameters ({:.3}B; paper reports 0.98B with CLIP ViT-B/32 and FiLM-ResNet50)",
            n as f64 / 1e9
        );
        assert!(n > 100_000_000, "{n}");
        let mut parts: std::collections::BTreeMap<String, i64> = Default::default();
        for (name, t) in p.var_store().variables() {
            let key: Vec<&str> = name.split('.').take(2).collect();
            *parts.entry(key.join(".")).or_default() += t.numel() as i64;
        }
        println!("  by module: {parts:?}");
        p.set_training(false);
        let obs = common::random_obs(&cfg, 1);
        let (cond, _) = tch::no_grad(|| p.conditioning(&obs, false)).expect("conditioning");
        assert_eq!(cond.obs.size(), [1, 8, 1024]);
        let x = Tensor::randn([1, 10, 7], (Kind::Float, tch::Device::Cpu));
        let (d, routings) = tch::no_grad(|| {
            p.head()
                .denoise(&x, &Tensor::from_slice(&[1.0f32]), &cond, false)
        });
        assert_eq!(d.size(), [1, 10, 7]);
        assert_eq!(routings.len(), 12);
        assert!(
            routings
                .iter()
                .all(|r| r.probs.size() == [1, 4] && r.indices.size() == [1, 2])
        );
    }
}

#[test]
fn routing_ablations_size_the_knowledge_projection() {
    tch::manual_seed(2);
    let mut sizes = Vec::new();
    for r in [
        stellar_policy::RoutingAblation::Full,
        stellar_policy::RoutingAblation::NoKnow,
        stellar_policy::RoutingAblation::FROnly,
        stellar_policy::RoutingAblation::FSOnly,
    ] {
        let mut cfg = common::tiny_cfg(Variant::TStellar);
        cfg.routing = r;
        let p = StellarPolicy::new(cfg.clone()).expect("builds");
        let (loss, _) = p.forward(&common::random_batch(&cfg, 2)).expect("forward");
        assert!(loss.double_value(&[]).is_finite());
        let w = &p.var_store().variables()["know.proj.weight"];
        sizes.push(w.size()[1]);
    }
    // z (10) + f_R (10) + f_S (16); z; z + f_R; z + f_S.
    assert_eq!(sizes, vec![36, 10, 20, 26]);
}

#[test]
fn state_only_policy_uses_the_state_as_its_observation_token() {
    tch::manual_seed(0);
    for v in [Variant::Er, Variant::TStellar, Variant::TsStellar] {
        let mut cfg = common::tiny_cfg(v);
        cfg.data.cameras.clear();
        cfg.validate().expect("a state-only configuration is valid");
        assert_eq!(cfg.obs_tokens(), 1);
        let p = StellarPolicy::new(cfg.clone()).expect("builds");
        let batch = common::random_batch(&cfg, 3);
        assert!(batch.obs.images.is_empty());
        let (_, d) = p.forward(&batch).expect("forward");
        assert!(d.total.is_finite(), "{v:?}: {d:?}");
        let (cond, _) = p.conditioning(&batch.obs, false).expect("conditioning");
        assert_eq!(cond.obs.size(), [3, 1, cfg.width]);
        // The token is the state's: another state gives another token, the same state the same.
        let mut other = common::copy_obs(&batch.obs);
        other.proprio += 1.0;
        let (cond2, _) = p.conditioning(&other, false).expect("conditioning");
        let (cond3, _) = p.conditioning(&batch.obs, false).expect("conditioning");
        assert!(common::max_abs_diff(&cond.obs, &cond2.obs) > 1e-3, "{v:?}");
        assert!(common::max_abs_diff(&cond.obs, &cond3.obs) < 1e-6, "{v:?}");
    }
}
