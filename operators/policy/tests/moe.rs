//! Router top-k and renormalisation, the load-balancing loss on hand cases, and that the
//! router's input really contains the knowledge token.
mod common;

use stellar_policy::moe::{Routing, load_balancing_loss, route};
use stellar_policy::{Policy, StellarPolicy, Variant};
use tch::{Kind, Tensor};

#[test]
fn eval_routing_picks_top2_and_renormalises() {
    let logits = Tensor::from_slice(&[1.0f32, 3.0, 2.0, 0.0, 0.5, 0.1, 0.2, 4.0]).view([2, 4]);
    let r = route(&logits, 2, false);
    let idx = Vec::<i64>::try_from(r.indices.flatten(0, -1)).expect("ints");
    assert_eq!(idx, vec![1, 2, 3, 0]);
    let p = Vec::<f32>::try_from(r.probs.flatten(0, -1)).expect("floats");
    let g = Vec::<f32>::try_from(r.gates.flatten(0, -1)).expect("floats");
    // Row 0: softmax, then experts 1 and 2 renormalised: e^3 / (e^3 + e^2), e^2 / (e^3 + e^2).
    let e = |x: f32| x.exp();
    let (g1, g2) = (e(3.0) / (e(3.0) + e(2.0)), e(2.0) / (e(3.0) + e(2.0)));
    assert!((g[1] - g1).abs() < 1e-6 && (g[2] - g2).abs() < 1e-6 && g[0] == 0.0 && g[3] == 0.0);
    let z0: f32 = [1.0f32, 3.0, 2.0, 0.0].iter().map(|&x| e(x)).sum();
    assert!((p[0] - e(1.0) / z0).abs() < 1e-6);
    // Row 1: experts 3 and 0.
    assert!((g[7] - e(4.0) / (e(4.0) + e(0.5))).abs() < 1e-6 && g[5] == 0.0 && g[6] == 0.0);
    let sums =
        Vec::<f32>::try_from(r.gates.sum_dim_intlist(-1, false, Kind::Float)).expect("floats");
    assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-6));
}

#[test]
fn training_routing_samples_distinct_experts_by_probability() {
    tch::manual_seed(3);
    // Probabilities 0.6, 0.3, 0.1 (and ~0): top-2 sampled without replacement.
    let p = Tensor::from_slice(&[0.6f32, 0.3, 0.1, 1e-9])
        .log()
        .unsqueeze(0)
        .repeat([20_000, 1]);
    let r = route(&p, 2, true);
    let idx = r.indices;
    assert!(
        idx.select(1, 0)
            .ne_tensor(&idx.select(1, 1))
            .all()
            .int64_value(&[])
            == 1,
        "distinct experts"
    );
    let counts = idx
        .one_hot(4)
        .sum_dim_intlist(1, false, Kind::Float)
        .mean_dim(0, false, Kind::Float);
    // P(i chosen in 2 draws without replacement) = p_i + sum_{j != i} p_j p_i / (1 - p_j).
    let pr = [0.6f64, 0.3, 0.1];
    for i in 0..3 {
        let want = pr[i]
            + (0..3)
                .filter(|&j| j != i)
                .map(|j| pr[j] * pr[i] / (1.0 - pr[j]))
                .sum::<f64>();
        let got = counts.double_value(&[i as i64]);
        assert!((got - want).abs() < 0.015, "expert {i}: {got} vs {want}");
    }
    assert!(counts.double_value(&[3]) < 1e-3);
    let sums = r.gates.sum_dim_intlist(-1, false, Kind::Float);
    assert!((sums - 1.0).abs().max().double_value(&[]) < 1e-6);
}

#[test]
fn load_balancing_loss_hand_cases() {
    // Uniform router probabilities, every expert used equally: N_e * sum_i (1/4)(1/4) = 1.
    let probs = Tensor::full([4, 4], 0.25, (Kind::Float, tch::Device::Cpu));
    let indices = Tensor::from_slice(&[0i64, 1, 2, 3, 0, 1, 2, 3]).view([4, 2]);
    let r = Routing {
        gates: probs.copy(),
        probs,
        indices,
    };
    assert!((load_balancing_loss(&r).double_value(&[]) - 1.0).abs() < 1e-6);
    // Hand case: B = 2, E = 4, k = 2.
    let probs = Tensor::from_slice(&[0.7f32, 0.2, 0.1, 0.0, 0.5, 0.3, 0.1, 0.1]).view([2, 4]);
    let indices = Tensor::from_slice(&[0i64, 1, 0, 1]).view([2, 2]);
    // P = (0.6, 0.25, 0.1, 0.05), f = (0.5, 0.5, 0, 0): 4 * (0.3 + 0.125) = 1.7.
    let r = Routing {
        gates: probs.copy(),
        probs,
        indices,
    };
    assert!((load_balancing_loss(&r).double_value(&[]) - 1.7).abs() < 1e-6);
}

#[test]
fn perturbing_the_knowledge_token_changes_routing() {
    tch::manual_seed(4);
    let cfg = common::tiny_cfg(Variant::TStellar);
    let mut policy = StellarPolicy::new(cfg.clone()).expect("builds");
    policy.set_training(false);
    let obs = common::random_obs(&cfg, 4);
    let (mut cond, _) = policy.conditioning(&obs, false).expect("conditioning");
    let x = Tensor::randn(
        [4, cfg.chunk, cfg.data.action_dim],
        (Kind::Float, tch::Device::Cpu),
    );
    let c_noise = Tensor::full([4], 0.1, (Kind::Float, tch::Device::Cpu));
    let head = policy.head();
    let (out_a, ra) = tch::no_grad(|| head.network(&x, &c_noise, &cond, false));
    let know = cond.know.take().expect("T-Stellar has e_know");
    let f_ro = head.routing_features(
        &stellar_policy::transformer::Conditioning {
            know: Some(know.copy()),
            ..cond_clone(&cond)
        },
        &head.noise_token(&c_noise),
    );
    // The knowledge token is the first W entries of the router input.
    assert!(common::max_abs_diff(&f_ro.narrow(1, 0, cfg.width), &know) == 0.0);
    cond.know = Some(&know + Tensor::randn_like(&know) * 2.0);
    let (out_b, rb) = tch::no_grad(|| head.network(&x, &c_noise, &cond, false));
    for (a, b) in ra.iter().zip(&rb) {
        assert!(
            common::max_abs_diff(&a.probs, &b.probs) > 1e-4,
            "router probabilities must move with e_know"
        );
    }
    assert!(common::max_abs_diff(&out_a, &out_b) > 1e-5);
    // Same e_know, different action noise input: routing is per sample and ignores the action tokens.
    cond.know = Some(know);
    let (_, rc) = tch::no_grad(|| head.network(&(x.randn_like()), &c_noise, &cond, false));
    assert!(common::max_abs_diff(&ra[0].probs, &rc[0].probs) < 1e-6);
    let _ = policy.predict_action_chunk(&obs).expect("samples");
}

fn cond_clone(
    c: &stellar_policy::transformer::Conditioning,
) -> stellar_policy::transformer::Conditioning {
    stellar_policy::transformer::Conditioning {
        know: c.know.as_ref().map(|t| t.shallow_clone()),
        lang: c.lang.shallow_clone(),
        obs: c.obs.shallow_clone(),
        proprio: c.proprio.shallow_clone(),
    }
}

/// Routing sensitivity by hand: the routing distributions with e_know (or e_lang) of another
/// batch put in, against the original, as mean total-variation distances.
#[test]
fn routing_sensitivity_matches_swapped_routing_by_hand() {
    use stellar_policy::transformer::Conditioning;
    tch::manual_seed(7);
    let cfg = common::tiny_cfg(Variant::TStellar);
    let policy = StellarPolicy::new(cfg.clone()).expect("policy");
    let (a, b) = (common::random_obs(&cfg, 3), common::random_obs(&cfg, 3));
    let got = policy
        .routing_sensitivity(&a, &b)
        .expect("sensitivity")
        .expect("T-Stellar has e_know");
    let (ca, _) = policy.conditioning(&a, false).expect("conditioning");
    let (cb, _) = policy.conditioning(&b, false).expect("conditioning");
    let swap = |know: &Tensor, lang: &Tensor| Conditioning {
        know: Some(know.shallow_clone()),
        lang: lang.shallow_clone(),
        obs: ca.obs.shallow_clone(),
        proprio: ca.proprio.shallow_clone(),
    };
    let (ka, kb) = (
        ca.know.as_ref().expect("know"),
        cb.know.as_ref().expect("know"),
    );
    let rows = |t: &Tensor| -> Vec<Vec<f64>> {
        let t = t.to_kind(Kind::Double);
        (0..t.size()[0])
            .map(|i| Vec::<f64>::try_from(t.get(i)).expect("row"))
            .collect()
    };
    let tv = |p: &Tensor, q: &Tensor| -> f64 {
        let (p, q) = (rows(p), rows(q));
        p.iter()
            .zip(&q)
            .map(|(x, y)| 0.5 * x.iter().zip(y).map(|(u, v)| (u - v).abs()).sum::<f64>())
            .sum::<f64>()
            / p.len() as f64
    };
    let (mut know, mut lang, mut n) = (0.0, 0.0, 0.0);
    let mut bases = Vec::new();
    tch::no_grad(|| {
        for sigma in policy.head().sampling_sigmas() {
            let base = policy.head().routing_probs(&ca, sigma);
            let k = policy.head().routing_probs(&swap(kb, &ca.lang), sigma);
            let l = policy.head().routing_probs(&swap(ka, &cb.lang), sigma);
            for i in 0..base.len() {
                know += tv(&base[i], &k[i]);
                lang += tv(&base[i], &l[i]);
                n += 1.0;
            }
            bases.push(base);
        }
    });
    let (mut noise, mut pairs) = (0.0, 0.0);
    for i in 0..bases.len() {
        for j in i + 1..bases.len() {
            for (p, q) in bases[i].iter().zip(&bases[j]) {
                noise += tv(p, q);
                pairs += 1.0;
            }
        }
    }
    assert!(pairs > 0.0);
    assert!(
        (got.noise - noise / pairs).abs() < 1e-6,
        "{} vs {}",
        got.noise,
        noise / pairs
    );
    assert!(
        (got.know - know / n).abs() < 1e-6,
        "{} vs {}",
        got.know,
        know / n
    );
    assert!(
        (got.lang - lang / n).abs() < 1e-6,
        "{} vs {}",
        got.lang,
        lang / n
    );
    assert!(got.know > 0.0 && got.lang > 0.0 && got.know <= 1.0 && got.lang <= 1.0);
    // A batch against itself moves nothing; ER has no e_know to swap.
    let same = policy
        .routing_sensitivity(&a, &common::copy_obs(&a))
        .expect("sensitivity")
        .expect("know");
    assert_eq!((same.know, same.lang), (0.0, 0.0));
    assert_eq!(
        same.noise, got.noise,
        "the noise term depends on batch a only"
    );
    let er_cfg = common::tiny_cfg(Variant::Er);
    let er = StellarPolicy::new(er_cfg.clone()).expect("policy");
    let (ea, eb) = (
        common::random_obs(&er_cfg, 2),
        common::random_obs(&er_cfg, 2),
    );
    assert!(er.routing_sensitivity(&ea, &eb).expect("er").is_none());
    // Batches of different sizes are refused.
    assert!(
        policy
            .routing_sensitivity(&a, &common::random_obs(&cfg, 2))
            .is_err()
    );
}

/// The `no_know` routing ablation takes e_know out of the routers' input: swapping it between
/// batches moves no routing, while with full routing it does; the knowledge token stays in the
/// denoiser's sequence, so the actions still depend on it.
#[test]
fn no_know_routing_ignores_e_know() {
    tch::manual_seed(9);
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    cfg.routing = stellar_policy::RoutingAblation::NoKnow;
    let policy = StellarPolicy::new(cfg.clone()).expect("policy");
    let (a, b) = (common::random_obs(&cfg, 3), common::random_obs(&cfg, 3));
    let s = policy
        .routing_sensitivity(&a, &b)
        .expect("sensitivity")
        .expect("no_know still has e_know");
    assert_eq!(s.know, 0.0, "{s:?}");
    assert!(s.lang > 0.0, "{s:?}");
    tch::manual_seed(9);
    let mut full_cfg = cfg.clone();
    full_cfg.routing = stellar_policy::RoutingAblation::Full;
    let full = StellarPolicy::new(full_cfg).expect("policy");
    let f = full
        .routing_sensitivity(&a, &b)
        .expect("sensitivity")
        .expect("T-Stellar has e_know");
    assert!(f.know > 0.0, "{f:?}");
}

#[test]
fn router_input_norm_adds_one_layer_norm_per_source_and_is_off_by_default() {
    tch::manual_seed(4);
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    // Off: the paper's concatenation, and nothing in the configuration's text (so the hash of
    // every configuration written before the option stays the same).
    let text = toml::to_string(&cfg.moe).expect("toml");
    assert!(!text.contains("router_input_norm"), "{text}");
    let plain = StellarPolicy::new(cfg.clone()).expect("policy");
    let names = |p: &StellarPolicy| -> Vec<String> {
        p.var_store()
            .variables()
            .into_keys()
            .filter(|n| n.contains("route_norm"))
            .collect()
    };
    assert!(names(&plain).is_empty());

    cfg.moe.router_input_norm = true;
    let text = toml::to_string(&cfg.moe).expect("toml");
    assert!(text.contains("router_input_norm = true"), "{text}");
    let normed = StellarPolicy::new(cfg.clone()).expect("policy");
    let mut found = names(&normed);
    found.sort();
    for source in ["know", "lang", "noise"] {
        for param in ["weight", "bias"] {
            assert!(
                found
                    .iter()
                    .any(|n| n.ends_with(&format!("route_norm_{source}.{param}"))),
                "route_norm_{source}.{param} missing from {found:?}"
            );
        }
    }
    // The routers still read every source: swapping e_know or e_lang moves the routing.
    let (a, b) = (common::random_obs(&cfg, 3), common::random_obs(&cfg, 3));
    let s = normed
        .routing_sensitivity(&a, &b)
        .expect("sensitivity")
        .expect("T-Stellar has e_know");
    assert!(s.know > 0.0 && s.lang > 0.0 && s.know.is_finite(), "{s:?}");

    // ER has no e_know: two norms.
    let mut er = common::tiny_cfg(Variant::Er);
    er.moe.router_input_norm = true;
    let er = StellarPolicy::new(er).expect("policy");
    assert_eq!(names(&er).len(), 4, "{:?}", names(&er));
}
