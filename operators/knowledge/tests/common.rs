//! Shared synthetic data for the tests (seeded).

#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the formulas
#![allow(dead_code)]

use ndarray::Array2;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// `k` Gaussian clusters in `d` dimensions: centres ~ N(0, spread^2) at least `min_sep` apart,
/// `n_per` points each with noise `noise`. Returns points (cluster by cluster) and labels.
pub fn clusters(
    d: usize,
    k: usize,
    n_per: usize,
    spread: f64,
    min_sep: f64,
    noise: f64,
    seed: u64,
) -> (Array2<f64>, Vec<usize>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let c = Normal::new(0.0, spread).expect("normal");
    let e = Normal::new(0.0, noise).expect("normal");
    let mut centres: Vec<Vec<f64>> = Vec::new();
    while centres.len() < k {
        let cand: Vec<f64> = (0..d).map(|_| c.sample(&mut rng)).collect();
        let ok = centres.iter().all(|o| {
            o.iter()
                .zip(&cand)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt()
                >= min_sep
        });
        if ok {
            centres.push(cand);
        }
    }
    let mut x = Array2::zeros((k * n_per, d));
    let mut labels = Vec::new();
    for (j, ctr) in centres.iter().enumerate() {
        for i in 0..n_per {
            for a in 0..d {
                x[[j * n_per + i, a]] = ctr[a] + e.sample(&mut rng);
            }
            labels.push(j);
        }
    }
    let _ = rng.random::<u8>();
    (x, labels)
}
