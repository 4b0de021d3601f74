//! The knowledge-space interface against hand computations: responsibilities, the mixture
//! KL, the relation embedding, the top-K semantic embedding, and prior validation.
mod common;

use stellar_policy::knowledge_embed::{KnowledgeEmbedding, relation_embedding};
use stellar_policy::prior::mixture_kl;
use stellar_policy::{
    KnowledgePrior, KnowledgeSnapshotTensors, RoutingAblation, StellarPolicy, Variant,
};
use tch::{Device, Kind, Tensor, nn};

fn prior() -> KnowledgeSnapshotTensors {
    // K = 2, D = 2.
    KnowledgeSnapshotTensors::new(
        &[3.0, 1.0],
        &[0.0, 0.0, 2.0, -1.0],
        &[1.0, 1.0, 0.25, 4.0],
        2,
        Device::Cpu,
    )
    .expect("prior")
}

fn normal_pdf(x: f64, m: f64, v: f64) -> f64 {
    (-(x - m).powi(2) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
}

#[test]
fn responsibilities_are_the_mixture_posterior() {
    let p = prior();
    let z = [0.7f64, -0.3];
    let r = p.responsibilities(&Tensor::from_slice(&[z[0] as f32, z[1] as f32]).view([1, 2]));
    let a = 0.75 * normal_pdf(z[0], 0.0, 1.0) * normal_pdf(z[1], 0.0, 1.0);
    let b = 0.25 * normal_pdf(z[0], 2.0, 0.25) * normal_pdf(z[1], -1.0, 4.0);
    assert!((r.double_value(&[0, 0]) - a / (a + b)).abs() < 1e-6);
    assert!((r.double_value(&[0, 1]) - b / (a + b)).abs() < 1e-6);
    // Far from everything the log-sum-exp keeps rows finite and normalised.
    let far = p.responsibilities(&Tensor::from_slice(&[1e3f32, -1e3]).view([1, 2]));
    assert!((far.sum(Kind::Float).double_value(&[]) - 1.0).abs() < 1e-6);
}

#[test]
fn mixture_kl_matches_closed_form() {
    let p = prior();
    let (mu, lv) = ([0.5f64, 1.0], [-1.0f64, 0.3]);
    let w = [0.4f64, 0.6];
    let kl_k = |m: [f64; 2], v: [f64; 2]| -> f64 {
        (0..2)
            .map(|d| {
                0.5 * (v[d].ln() - lv[d] + (lv[d].exp() + (mu[d] - m[d]).powi(2)) / v[d] - 1.0)
            })
            .sum()
    };
    let want = w[0] * kl_k([0.0, 0.0], [1.0, 1.0]) + w[1] * kl_k([2.0, -1.0], [0.25, 4.0]);
    let t = |x: [f64; 2]| Tensor::from_slice(&x).to_kind(Kind::Float).view([1, 2]);
    let got = mixture_kl(&t(mu), &t(lv), &t(w), &p).double_value(&[0]);
    assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    // KL to N(0, I) of N(0, I) is zero.
    let std = KnowledgeSnapshotTensors::standard_normal(2, Device::Cpu).expect("prior");
    let zero = mixture_kl(
        &t([0.0, 0.0]),
        &t([0.0, 0.0]),
        &Tensor::ones([1, 1], (Kind::Float, Device::Cpu)),
        &std,
    );
    assert!(zero.double_value(&[0]).abs() < 1e-7);
}

#[test]
fn relation_and_semantic_embeddings_by_hand() {
    let p = prior();
    let z = Tensor::from_slice(&[1.0f32, 1.0]).view([1, 2]);
    let r = Tensor::from_slice(&[0.25f32, 0.75]).view([1, 2]);
    // 0.25 |(1,1) - (0,0)| + 0.75 |(1,1) - (2,-1)| = (0.25 + 0.75, 0.25 + 1.5).
    let f_r = relation_embedding(&z, &r, &p);
    assert!(common::max_abs_diff(&f_r, &Tensor::from_slice(&[1.0f32, 1.75]).view([1, 2])) < 1e-6);

    // f_S with top-1 of a K = 2 prior: only the most probable component's embedding, scaled by p_k.
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    cfg.vae.latent_dim = 2;
    cfg.knowledge.top_k = 1;
    cfg.knowledge.embed_dim = 3;
    cfg.routing = RoutingAblation::FSOnly;
    let vs = nn::VarStore::new(Device::Cpu);
    let ke = KnowledgeEmbedding::new(&(vs.root() / "know"), &cfg, 1);
    let f = ke.features(0, &z, &p);
    assert_eq!(f.size(), [1, 2 + 3]);
    let resp = p.responsibilities(&z);
    let (pk, k) = if resp.double_value(&[0, 0]) > resp.double_value(&[0, 1]) {
        (resp.double_value(&[0, 0]), 0)
    } else {
        (resp.double_value(&[0, 1]), 1)
    };
    let table = &vs.variables()["know.embed0.weight"];
    let want = table.get(k) * pk;
    assert!(common::max_abs_diff(&f.narrow(1, 2, 3).squeeze_dim(0), &want) < 1e-6);
    assert!(common::max_abs_diff(&f.narrow(1, 0, 2), &z) == 0.0);
}

#[test]
fn priors_are_validated() {
    assert!(
        KnowledgeSnapshotTensors::new(&[1.0], &[0.0], &[0.0], 1, Device::Cpu).is_err(),
        "zero variance"
    );
    assert!(
        KnowledgeSnapshotTensors::new(&[0.0, 0.0], &[0.0, 0.0], &[1.0, 1.0], 1, Device::Cpu)
            .is_err(),
        "zero weights"
    );
    assert!(
        KnowledgeSnapshotTensors::new(&[1.0], &[0.0, 1.0], &[1.0], 1, Device::Cpu).is_err(),
        "length"
    );
    let cfg = common::tiny_cfg(Variant::TStellar);
    let mut p = StellarPolicy::new(cfg).expect("builds");
    let wrong_d = KnowledgeSnapshotTensors::standard_normal(3, Device::Cpu).expect("prior");
    let e = p
        .set_task_prior(Box::new(wrong_d))
        .expect_err("latent size")
        .to_string();
    assert!(e.contains("latent_dim"), "{e}");
    let too_many = KnowledgeSnapshotTensors::new(
        &vec![1.0; 40],
        &vec![0.0; 400],
        &vec![1.0; 400],
        10,
        Device::Cpu,
    )
    .expect("prior");
    assert!(
        p.set_task_prior(Box::new(too_many))
            .expect_err("K")
            .to_string()
            .contains("max_components")
    );
    let mut ks = StellarPolicy::new(common::tiny_cfg(Variant::WoKs)).expect("builds");
    let ok = KnowledgeSnapshotTensors::standard_normal(10, Device::Cpu).expect("prior");
    assert!(
        ks.set_task_prior(Box::new(ok)).is_err(),
        "w/o KS keeps N(0, I)"
    );
}

#[test]
fn f_s_follows_the_slots_not_the_positions() {
    let mut cfg = common::tiny_cfg(Variant::TStellar);
    cfg.vae.latent_dim = 2;
    cfg.knowledge.top_k = 2;
    cfg.knowledge.embed_dim = 3;
    cfg.knowledge.max_components = 4;
    cfg.routing = RoutingAblation::FSOnly;
    let vs = nn::VarStore::new(Device::Cpu);
    let ke = KnowledgeEmbedding::new(&(vs.root() / "know"), &cfg, 1);
    // The same two components, in the other order: with their slots they read the same rows.
    let a = prior().with_slots(&[3, 1]).expect("slots");
    let b = swapped_prior().with_slots(&[1, 3]).expect("slots");
    let z = Tensor::from_slice(&[1.0f32, 1.0, 0.2, -0.4]).view([2, 2]);
    let fa = ke.features(0, &z, &a);
    let fb = ke.features(0, &z, &b);
    assert!(fa.equal(&fb), "f_S reads the component's row, bit for bit");
    let table = &vs.variables()["know.embed0.weight"];
    assert!(
        ke.component_embeddings(0, &a)
            .equal(&table.index_select(0, &Tensor::from_slice(&[3i64, 1])))
    );
    // Without slots the positions index the table: the swap changes f_S.
    let fb_pos = ke.features(0, &z, &swapped_prior());
    assert!(!fa.equal(&fb_pos));
    // Slots outside the table, or repeated, are refused.
    assert!(prior().with_slots(&[0, 0]).is_err());
    assert!(prior().with_slots(&[0]).is_err());
    let mut p = StellarPolicy::new(cfg).expect("builds");
    let outside = prior().with_slots(&[0, 4]).expect("distinct");
    let err = p.set_task_prior(Box::new(outside)).unwrap_err().to_string();
    assert!(err.contains("outside"), "{err}");
}

/// [`prior`]'s two components in the other order.
fn swapped_prior() -> KnowledgeSnapshotTensors {
    KnowledgeSnapshotTensors::new(
        &[1.0, 3.0],
        &[2.0, -1.0, 0.0, 0.0],
        &[0.25, 4.0, 1.0, 1.0],
        2,
        Device::Cpu,
    )
    .expect("prior")
}
