//! The policy's API: p_k, KL to each component, relation term, top-K, and the snapshot.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

mod common;

use ndarray::{Array2, array};
use stellar_knowledge::snapshot::SNAPSHOT_FORMAT;
use stellar_knowledge::{
    KnowledgeConfig, KnowledgeIndex, KnowledgeSnapshot, MemoVb, ModelKind, ObsKind,
};

fn two_component_snapshot() -> KnowledgeSnapshot {
    KnowledgeSnapshot {
        format: SNAPSHOT_FORMAT,
        version: 7,
        model: ModelKind::Dpmm,
        obs: ObsKind::Diag,
        k: 2,
        d: 2,
        counts: vec![60.0, 40.0],
        means: vec![vec![0.0, 0.0], vec![3.0, -1.0]],
        variances: vec![vec![1.0, 0.5], vec![2.0, 0.25]],
        covariances: None,
        weights: vec![0.55, 0.4],
        elbo: None,
        ids: Vec::new(),
        slots: Vec::new(),
    }
}

fn gauss_logpdf_diag(z: &[f64], m: &[f64], v: &[f64]) -> f64 {
    z.iter()
        .zip(m)
        .zip(v)
        .map(|((z, m), v)| {
            -0.5 * (2.0 * std::f64::consts::PI * v).ln() - 0.5 * (z - m) * (z - m) / v
        })
        .sum()
}

#[test]
fn responsibilities_match_closed_form() {
    let s = two_component_snapshot();
    let idx = KnowledgeIndex::new(&s).expect("index");
    let z = array![[0.5, 0.1], [2.5, -0.8], [10.0, 3.0]];
    let p = idx.responsibilities(z.view()).expect("p");
    for i in 0..3 {
        let zi = z.row(i).to_vec();
        let a = s.weights[0].ln() + gauss_logpdf_diag(&zi, &s.means[0], &s.variances[0]);
        let b = s.weights[1].ln() + gauss_logpdf_diag(&zi, &s.means[1], &s.variances[1]);
        let p0 = 1.0 / (1.0 + (b - a).exp());
        assert!(
            (p[[i, 0]] - p0).abs() < 1e-12,
            "row {i}: {} vs {p0}",
            p[[i, 0]]
        );
        assert!((p.row(i).sum() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn kl_relation_and_top_k() {
    let s = two_component_snapshot();
    let idx = KnowledgeIndex::new(&s).expect("index");
    // KL of a component to itself is 0; to the other matches the closed form.
    let mut kl = vec![0.0; 2];
    idx.kl_into(&s.means[0], &s.variances[0], &mut kl)
        .expect("kl");
    assert!(kl[0].abs() < 1e-12);
    let want: f64 = (0..2)
        .map(|a| {
            let (m0, v0, m1, v1) = (
                s.means[0][a],
                s.variances[0][a],
                s.means[1][a],
                s.variances[1][a],
            );
            0.5 * ((v1 / v0).ln() + (v0 + (m0 - m1) * (m0 - m1)) / v1 - 1.0)
        })
        .sum();
    assert!((kl[1] - want).abs() < 1e-12, "{} vs {want}", kl[1]);

    // The full-covariance path agrees with the diagonal one on diagonal covariances.
    let mut full = s.clone();
    full.obs = ObsKind::Full;
    full.covariances = Some(
        s.variances
            .iter()
            .map(|v| vec![v[0], 0.0, 0.0, v[1]])
            .collect(),
    );
    let fidx = KnowledgeIndex::new(&full).expect("full index");
    let mut kl_full = vec![0.0; 2];
    fidx.kl_into(&[0.3, -0.2], &[0.7, 1.3], &mut kl_full)
        .expect("kl");
    idx.kl_into(&[0.3, -0.2], &[0.7, 1.3], &mut kl).expect("kl");
    for j in 0..2 {
        assert!((kl[j] - kl_full[j]).abs() < 1e-12);
    }

    let z = array![[1.0, 1.0]];
    let mu = array![[1.0, 1.0]];
    let var = array![[0.5, 0.5]];
    let t = idx
        .terms(z.view(), mu.view(), var.view(), 1)
        .expect("terms");
    let p = t.p.row(0).to_vec();
    for a in 0..2 {
        let want = p[0] * (1.0 - s.means[0][a]).abs() + p[1] * (1.0 - s.means[1][a]).abs();
        assert!((t.relation[[0, a]] - want).abs() < 1e-12);
    }
    assert!((t.l_kl[0] - (p[0] * t.kl[[0, 0]] + p[1] * t.kl[[0, 1]])).abs() < 1e-12);
    assert_eq!(t.top[0], vec![if p[0] >= p[1] { 0 } else { 1 }]);
    assert_eq!(
        KnowledgeIndex::top_k(&[0.1, 0.5, 0.2, 0.2], 3),
        vec![1, 2, 3]
    );
}

#[test]
fn bad_queries_are_errors() {
    let idx = KnowledgeIndex::new(&two_component_snapshot()).expect("index");
    assert!(idx.responsibilities(Array2::zeros((0, 2)).view()).is_err());
    assert!(idx.responsibilities(Array2::zeros((3, 3)).view()).is_err());
    assert!(
        idx.responsibilities(array![[f64::NAN, 0.0]].view())
            .is_err()
    );
    let mut out = vec![0.0; 2];
    assert!(idx.kl_into(&[0.0, 0.0], &[0.0, 1.0], &mut out).is_err());
}

#[test]
fn snapshot_round_trips_and_rejects_bad_json() {
    let (x, _) = common::clusters(3, 3, 60, 3.0, 2.5, 0.3, 5);
    let m = MemoVb::fit(KnowledgeConfig::default(), x.view()).expect("fit");
    let snap = m.snapshot().expect("snapshot");
    assert_eq!(snap.k, m.k());
    assert_eq!(snap.version, m.version());
    assert!(snap.weights.iter().sum::<f64>() < 1.0);
    let back = KnowledgeSnapshot::from_json(&snap.to_json().expect("json")).expect("parse");
    assert_eq!(back, snap);
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("k.json");
    snap.save(&path).expect("save");
    assert_eq!(KnowledgeSnapshot::load(&path).expect("load"), snap);

    let mut v: serde_json::Value =
        serde_json::from_str(&snap.to_json().expect("json")).expect("value");
    v["format"] = serde_json::json!(99);
    assert!(KnowledgeSnapshot::from_json(&v.to_string()).is_err());
    v["format"] = serde_json::json!(SNAPSHOT_FORMAT);
    v["surprise"] = serde_json::json!(1);
    assert!(KnowledgeSnapshot::from_json(&v.to_string()).is_err());

    // p_k of points at the component means picks that component.
    let idx = KnowledgeIndex::new(&snap).expect("index");
    for (j, mean) in snap.means.iter().enumerate() {
        let mut p = vec![0.0; snap.k];
        idx.responsibilities_into(mean, &mut p).expect("p");
        assert_eq!(KnowledgeIndex::top_k(&p, 1), vec![j]);
    }
}
