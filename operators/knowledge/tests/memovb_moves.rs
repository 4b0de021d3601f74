//! memoVB with birth / merge / delete moves: recovers the true K from K = 1 on well-separated
//! clusters, keeps overlapping clusters together, never accepts a move that lowers the ELBO,
//! and the memoized fixed point equals the full-batch one.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

mod common;

use ndarray::Array2;
use stellar_knowledge::vb::full_batch_vb;
use stellar_knowledge::{KnowledgeConfig, MemoVb, ObsKind, Prior};

fn cfg(obs: ObsKind, seed: u64) -> KnowledgeConfig {
    KnowledgeConfig {
        obs,
        seed,
        laps: 20,
        ..KnowledgeConfig::default()
    }
}

fn assert_monotone(trace: &[f64], what: &str) {
    for w in trace.windows(2) {
        let tol = 1e-9 * w[0].abs().max(1.0);
        assert!(
            w[1] >= w[0] - tol,
            "{what}: ELBO fell from {} to {}",
            w[0],
            w[1]
        );
    }
}

fn recovers(d: usize, k: usize, obs: ObsKind, seed: u64) {
    let (x, _) = common::clusters(d, k, 120, 3.0, 2.5, 0.3, seed);
    let m = MemoVb::fit(cfg(obs, seed), x.view()).expect("fit");
    assert_eq!(
        m.k(),
        k,
        "D={d} K={k} {obs:?}: found K={} history={:?}",
        m.k(),
        m.history()
            .iter()
            .map(|h| (h.k, h.moves.clone()))
            .collect::<Vec<_>>()
    );
    assert_monotone(m.elbo_trace(), "memoVB trace");
    // Components sorted by size.
    let n = &m.total().n;
    for w in n.as_slice().expect("n").windows(2) {
        assert!(w[0] >= w[1] - 1e-9, "counts not sorted: {n}");
    }
}

#[test]
fn recovers_k_d2_k3() {
    recovers(2, 3, ObsKind::Diag, 1);
}

#[test]
fn recovers_k_d5_k6() {
    recovers(5, 6, ObsKind::Diag, 2);
}

#[test]
fn recovers_k_d10_k10() {
    recovers(10, 10, ObsKind::Diag, 3);
}

#[test]
fn recovers_k_d3_k8() {
    recovers(3, 8, ObsKind::Diag, 4);
}

#[test]
fn recovers_k_full_d3_k5() {
    recovers(3, 5, ObsKind::Full, 5);
}

#[test]
fn overlapping_clusters_stay_together() {
    // Two unit-variance clusters one standard deviation apart: a unimodal blob.
    let (a, _) = common::clusters(2, 1, 300, 0.0, 0.0, 1.0, 10);
    let mut x = Array2::zeros((600, 2));
    for i in 0..300 {
        x[[i, 0]] = a[[i, 0]];
        x[[i, 1]] = a[[i, 1]];
    }
    let (b, _) = common::clusters(2, 1, 300, 0.0, 0.0, 1.0, 11);
    for i in 0..300 {
        x[[300 + i, 0]] = b[[i, 0]] + 1.0;
        x[[300 + i, 1]] = b[[i, 1]];
    }
    let m = MemoVb::fit(cfg(ObsKind::Diag, 7), x.view()).expect("fit");
    assert_eq!(m.k(), 1, "overlap split into K={}", m.k());
}

#[test]
fn accepted_moves_raise_the_elbo() {
    let (x, _) = common::clusters(4, 5, 100, 3.0, 2.5, 0.3, 21);
    let mut m = MemoVb::new(cfg(ObsKind::Diag, 3), 4).expect("new");
    m.add_data(x.view()).expect("data");
    let mut prev = m.elbo().expect("elbo").total;
    let mut any = false;
    for _ in 0..10 {
        let r = m.lap().expect("lap");
        if !r.moves.is_empty() {
            any = true;
        }
        assert!(
            r.elbo.total >= prev - 1e-9 * prev.abs(),
            "lap lowered the ELBO: {prev} -> {}",
            r.elbo.total
        );
        prev = r.elbo.total;
    }
    assert!(any, "no move was ever accepted");
    assert_monotone(m.elbo_trace(), "trace");
}

#[test]
fn memoized_reaches_full_batch_fixed_point() {
    let (x, labels) = common::clusters(3, 4, 80, 3.0, 2.5, 0.5, 31);
    let n = x.nrows();
    let k = 4;
    let mut init = Array2::zeros((n, k));
    for (i, &l) in labels.iter().enumerate() {
        for j in 0..k {
            init[[i, j]] = if j == l { 0.55 } else { 0.15 };
        }
    }
    // The exact laps (no ELBO stop): the fixed point is reached to count_tol, not to the fast
    // path's relative ELBO change of 1e-6.
    let c = KnowledgeConfig {
        moves: false,
        laps: 200,
        count_tol: 1e-10,
        ..KnowledgeConfig::default().exact()
    };
    let prior = Prior::new(ObsKind::Diag, 3, c.sf, c.kappa0);
    let (full, _, hist) =
        full_batch_vb(x.view(), init.view(), &prior, c.gamma1, c.gamma0, 200).expect("full batch");
    let trace: Vec<f64> = hist.iter().map(|h| h.elbo.total).collect();
    assert_monotone(&trace, "full batch VB");

    let mut m = MemoVb::new(c, 3).expect("new");
    for b in 0..4 {
        let idx: Vec<usize> = (b..n).step_by(4).collect();
        let xb = x.select(ndarray::Axis(0), &idx);
        let rb = init.select(ndarray::Axis(0), &idx);
        m.add_batch_with_resp(xb.view(), rb.view()).expect("batch");
    }
    m.run_laps().expect("laps");
    assert_monotone(m.elbo_trace(), "memoVB");
    let memo = m.model().expect("model");
    let full_n = &hist.last().expect("hist").n_k;
    for j in 0..k {
        assert!(
            (m.total().n[j] - full_n[j]).abs() < 1e-6,
            "N_k {j}: {} vs {}",
            m.total().n[j],
            full_n[j]
        );
        for a in 0..3 {
            assert!((memo.obs.m[[j, a]] - full.obs.m[[j, a]]).abs() < 1e-8);
        }
    }
}

#[test]
fn warm_start_keeps_old_components_and_births_new_ones() {
    // Task 1: three clusters. Task 2: two new clusters far from them.
    let (x, _) = common::clusters(3, 5, 100, 4.0, 3.0, 0.3, 41);
    let task1 = x.slice(ndarray::s![..300, ..]).to_owned();
    let task2 = x.slice(ndarray::s![300.., ..]).to_owned();
    let mut m = MemoVb::fit(cfg(ObsKind::Diag, 9), task1.view()).expect("task 1");
    assert_eq!(m.k(), 3);
    let old_means = m.model().expect("model").obs.m.clone();
    let v1 = m.version();
    m.warm_start(task2.view()).expect("task 2");
    assert_eq!(m.k(), 5, "after task 2: K = {}", m.k());
    assert!(m.version() > v1);
    let new_means = &m.model().expect("model").obs.m;
    for old in old_means.outer_iter() {
        let best = new_means
            .outer_iter()
            .map(|n| {
                n.iter()
                    .zip(old.iter())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 1e-6 + 0.05,
            "old component {old} lost (nearest {best})"
        );
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let mut m = MemoVb::new(cfg(ObsKind::Diag, 0), 3).expect("new");
    let err = m
        .add_batch(Array2::zeros((0, 3)).view())
        .expect_err("empty");
    assert!(err.to_string().contains("empty batch"), "{err}");
    let err = m.add_batch(Array2::zeros((4, 2)).view()).expect_err("dim");
    assert!(err.to_string().contains("wrong dimension"), "{err}");
    let mut x = Array2::zeros((4, 3));
    x[[2, 1]] = f64::NAN;
    let err = m.add_batch(x.view()).expect_err("nan");
    assert!(
        err.to_string()
            .contains("non-finite value NaN at point 2, dimension 1"),
        "{err}"
    );
    assert!(m.run_laps().is_err(), "laps without data");
    let bad = KnowledgeConfig {
        gamma0: -1.0,
        ..KnowledgeConfig::default()
    };
    let err = MemoVb::new(bad, 3).expect_err("config");
    assert!(err.to_string().contains("gamma0"), "{err}");
}
