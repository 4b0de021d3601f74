//! Every parameter group receives gradient from L_total.
mod common;

use std::collections::BTreeMap;

use stellar_policy::{KnowledgeSnapshotTensors, Policy, StellarPolicy, Variant};

/// Group = the variable name without its last component and with the expert index dropped,
/// e.g. `head.block0.moe.expert` or `obs.resnet_static.s0b0.film`.
fn group_of(name: &str) -> String {
    let mut parts: Vec<&str> = name.split('.').collect();
    parts.pop();
    parts
        .iter()
        .map(|p| p.trim_end_matches(|c: char| c.is_ascii_digit() && p.starts_with("expert")))
        .collect::<Vec<_>>()
        .join(".")
}

fn check(variant: Variant) {
    tch::manual_seed(5);
    let cfg = common::tiny_cfg(variant);
    let mut p = StellarPolicy::new(cfg.clone()).expect("builds");
    if matches!(
        variant,
        Variant::TStellar | Variant::TsStellar | Variant::WoVae
    ) {
        // Three components, so KL, f_R and the top-2 of f_S see a real mixture.
        let d = cfg.vae.latent_dim as usize;
        let means: Vec<f64> = (0..3 * d)
            .map(|i| ((i * 7) % 5) as f64 * 0.3 - 0.6)
            .collect();
        let prior = KnowledgeSnapshotTensors::new(
            &[0.5, 0.3, 0.2],
            &means,
            &vec![0.5; 3 * d],
            d as i64,
            p.device(),
        )
        .expect("prior");
        p.set_task_prior(Box::new(prior)).expect("set");
    }
    let batch = common::random_batch(&cfg, 16);
    let (loss, _) = p.forward(&batch).expect("forward");
    loss.backward();
    let mut groups: BTreeMap<String, f64> = BTreeMap::new();
    for (name, t) in p.var_store().variables() {
        let g = t.grad();
        let norm = if g.defined() {
            g.abs().sum(tch::Kind::Double).double_value(&[])
        } else {
            0.0
        };
        *groups.entry(group_of(&name)).or_default() += norm;
    }
    let dead: Vec<&String> = groups
        .iter()
        .filter(|(_, n)| **n == 0.0 || !n.is_finite())
        .map(|(g, _)| g)
        .collect();
    assert!(
        dead.is_empty(),
        "{variant:?}: groups without gradient: {dead:?}"
    );
    assert!(
        groups.keys().any(|g| g.contains("router")) && groups.keys().any(|g| g.contains("film"))
    );
    if variant.has_knowledge() {
        assert!(
            groups.keys().any(|g| g.starts_with("know.")),
            "{:?}",
            groups.keys()
        );
    }
    println!("{variant:?}: {} groups all receive gradient", groups.len());
}

#[test]
fn t_stellar_every_group_has_gradient() {
    check(Variant::TStellar);
}

#[test]
fn ts_stellar_every_group_has_gradient() {
    check(Variant::TsStellar);
}

#[test]
fn er_and_ablations_every_group_has_gradient() {
    check(Variant::Er);
    check(Variant::WoVae);
    check(Variant::WoKs);
}
