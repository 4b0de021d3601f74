//! The fast laps (the default configuration: ELBO stop, bnpy's 1% birth retry, refinement of
//! the touched batches, laps over the round's batches) against the exact ones
//! (`KnowledgeConfig::exact`) on a continual schedule: tasks arriving one after another, each
//! with several rounds of drifting latents. Both must find the same components and the same
//! ELBO to a small tolerance, in no more laps.

use ndarray::Array2;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use stellar_knowledge::{KnowledgeConfig, KnowledgeSpace, RefineScope, SpaceKind, SweepScope};

/// Task `t`'s latents: four overlapping clusters of 60 points in 6-D, moved by a drift that
/// grows with the round.
fn task(t: usize, round: usize) -> Array2<f64> {
    let mut rng = StdRng::seed_from_u64(100 * t as u64 + round as u64);
    let centre = Normal::new(0.0, 2.0).expect("sd > 0");
    let mut crng = StdRng::seed_from_u64(t as u64);
    let c: Vec<Vec<f64>> = (0..4)
        .map(|_| (0..6).map(|_| centre.sample(&mut crng)).collect())
        .collect();
    let noise = Normal::new(0.0, 0.5).expect("sd > 0");
    let drift = 0.05 * round as f64;
    Array2::from_shape_fn((240, 6), |(i, j)| {
        c[i % 4][j] + drift + noise.sample(&mut rng)
    })
}

/// Runs 5 tasks of 4 rounds; returns (K, ELBO, laps).
fn run(cfg: KnowledgeConfig) -> (usize, f64, usize) {
    let mut space = KnowledgeSpace::new(cfg, 6, SpaceKind::Tasks)
        .expect("space")
        .with_slots(16);
    for t in 0..5 {
        for r in 0..4 {
            space
                .update(t, (10 * t + r) as u64, task(t, r).view(), None)
                .expect("update");
        }
    }
    let m = space.memo();
    (m.k(), m.elbo().expect("fitted").total, m.history().len())
}

#[test]
fn the_fast_laps_find_what_the_exact_laps_find() {
    let fast = KnowledgeConfig {
        birth_threshold: Some(10),
        ..KnowledgeConfig::default()
    };
    assert_eq!(fast.refine, RefineScope::Touched);
    assert_eq!(fast.sweep, SweepScope::Round);
    let exact = fast.clone().exact();
    let (k_f, elbo_f, laps_f) = run(fast);
    let (k_e, elbo_e, laps_e) = run(exact);
    assert_eq!(k_f, k_e, "the same number of components");
    assert!(k_f >= 15, "most of the 20 clusters: K = {k_f}");
    let rel = (elbo_f - elbo_e).abs() / elbo_e.abs();
    assert!(
        rel < 1e-5,
        "ELBO {elbo_f} vs exact {elbo_e} ({rel:e} relative)"
    );
    assert!(laps_f < laps_e, "fast {laps_f} laps, exact {laps_e}");
}
