//! The differential collection gives the same global statistics as a direct sum after inserts
//! and retractions, exactly, on 1 and 2 workers.

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas

use std::collections::BTreeMap;

use ndarray::Array2;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use stellar_knowledge::{ObsKind, Summary};
use stellar_memovb::driver::run_rounds_fixed;
use stellar_memovb::{StatKey, Update, encode, run_rounds};

fn random_summary(rng: &mut StdRng, kind: ObsKind, n: usize, k: usize, d: usize) -> Summary {
    let x = Array2::from_shape_fn((n, d), |_| rng.random::<f64>() * 10.0 - 5.0);
    let mut r = Array2::from_shape_fn((n, k), |_| rng.random::<f64>() + 1e-3);
    for mut row in r.outer_iter_mut() {
        let s: f64 = row.sum();
        row.mapv_inplace(|v| v / s);
    }
    Summary::from_resp(kind, x.view(), r.view()).expect("summary")
}

fn direct(updates: &[&Update]) -> BTreeMap<StatKey, i128> {
    let mut m: BTreeMap<StatKey, i128> = BTreeMap::new();
    for u in updates {
        let (ss, sign) = match u {
            Update::Insert(_, s) => (s, 1),
            Update::Retract(_, s) => (s, -1),
        };
        for (k, v) in encode(ss).expect("encode") {
            *m.entry(k).or_insert(0) += sign * v;
        }
    }
    m.retain(|_, v| *v != 0);
    m
}

fn scenario(kind: ObsKind) -> Vec<Vec<Update>> {
    let mut rng = StdRng::seed_from_u64(42);
    let d = 3;
    let old: Vec<Summary> = (0..5)
        .map(|_| random_summary(&mut rng, kind, 40, 4, d))
        .collect();
    let new1 = random_summary(&mut rng, kind, 40, 4, d);
    // After a birth: batches re-expressed with K = 6.
    let born: Vec<Summary> = (0..5)
        .map(|_| random_summary(&mut rng, kind, 40, 6, d))
        .collect();
    vec![
        (0..5)
            .map(|b| Update::Insert(b as u64, old[b].clone()))
            .collect(),
        vec![
            Update::Retract(1, old[1].clone()),
            Update::Insert(1, new1.clone()),
            Update::Retract(3, old[3].clone()),
        ],
        (0..5)
            .flat_map(|b| {
                let prev = if b == 1 { new1.clone() } else { old[b].clone() };
                let mut v = Vec::new();
                if b != 3 {
                    v.push(Update::Retract(b as u64, prev));
                }
                v.push(Update::Insert(b as u64, born[b].clone()));
                v
            })
            .collect(),
        (0..5)
            .map(|b| Update::Retract(b as u64, born[b].clone()))
            .collect(),
    ]
}

fn check(workers: usize, kind: ObsKind) {
    let rounds = scenario(kind);
    let got = run_rounds_fixed(workers, &rounds).expect("dataflow");
    let mut so_far: Vec<&Update> = Vec::new();
    for (r, round) in rounds.iter().enumerate() {
        so_far.extend(round.iter());
        assert_eq!(
            got[r],
            direct(&so_far),
            "{workers} workers, round {r}: differs from the direct sum"
        );
    }
    // Everything retracted: exactly nothing left (floats would leave residue).
    assert!(
        got[3].is_empty(),
        "residue after full retraction: {:?}",
        got[3]
    );
    // The decoded f64 summary matches the float sum of the live batches to rounding.
    let dec = run_rounds(workers, kind, 3, &rounds).expect("decoded");
    let mut want = match &rounds[0][0] {
        Update::Insert(_, s) => Summary::zeros(kind, s.k(), 3),
        Update::Retract(..) => unreachable!(),
    };
    for u in &rounds[0] {
        if let Update::Insert(_, s) = u {
            want.add_assign(s).expect("add");
        }
    }
    for (a, b) in dec[0].x.iter().zip(want.x.iter()) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0));
    }
    for (a, b) in dec[0].n.iter().zip(want.n.iter()) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0));
    }
    assert_eq!(dec[2].k(), 6, "round 2 has the born components");
}

#[test]
fn one_worker_diag() {
    check(1, ObsKind::Diag);
}

#[test]
fn two_workers_diag() {
    check(2, ObsKind::Diag);
}

#[test]
fn two_workers_full() {
    check(2, ObsKind::Full);
}

#[test]
fn one_and_two_workers_agree_bit_for_bit() {
    let rounds = scenario(ObsKind::Diag);
    let a = run_rounds_fixed(1, &rounds).expect("1");
    let b = run_rounds_fixed(2, &rounds).expect("2");
    assert_eq!(a, b);
}

#[test]
fn unrepresentable_statistic_is_an_error() {
    let mut s = Summary::zeros(ObsKind::Diag, 1, 1);
    s.n[0] = f64::NAN;
    assert!(encode(&s).is_err());
    s.n[0] = 1e30;
    assert!(encode(&s).is_err());
}
