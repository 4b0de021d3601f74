//! t-SNE (van der Maaten and Hinton 2008), exact: for the few hundred points of an analysis
//! picture (the expert-activation map of the paper), no Barnes-Hut approximation needed.
//!
//! Gaussian affinities with a per-point bandwidth found by bisection to the target perplexity,
//! symmetrised; a Student-t map in 2-D fitted by gradient descent with momentum and early
//! exaggeration, as the paper describes. Deterministic: the start comes from `seed`.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::error::{Error, Result};

/// Settings of [`tsne`].
#[derive(Clone, Debug, PartialEq)]
pub struct TsneConfig {
    /// Effective number of neighbours (5-50 in the paper).
    pub perplexity: f64,
    /// Gradient steps.
    pub iterations: usize,
    /// Step size.
    pub learning_rate: f64,
    /// Seed of the initial map.
    pub seed: u64,
}

impl Default for TsneConfig {
    fn default() -> Self {
        Self {
            perplexity: 30.0,
            iterations: 750,
            learning_rate: 100.0,
            seed: 0,
        }
    }
}

/// The 2-D t-SNE map of `points` (all the same length), and its final KL divergence.
pub fn tsne(points: &[Vec<f64>], cfg: &TsneConfig) -> Result<(Vec<[f64; 2]>, f64)> {
    let n = points.len();
    let dim = points.first().map_or(0, Vec::len);
    if n < 4
        || dim == 0
        || points
            .iter()
            .any(|p| p.len() != dim || p.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::Matrix {
            origin: "tsne".into(),
            message: format!(
                "needs at least 4 finite points of one length; got {n} of length {dim}"
            ),
        });
    }
    let perplexity = cfg.perplexity.min((n - 1) as f64 / 3.0).max(1.0);
    let d2 = |i: usize, j: usize| -> f64 {
        points[i]
            .iter()
            .zip(&points[j])
            .map(|(a, b)| (a - b) * (a - b))
            .sum()
    };
    // Conditional affinities p_{j|i} at the bandwidth that gives the target entropy.
    let target = perplexity.ln();
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        let dist: Vec<f64> = (0..n).map(|j| d2(i, j)).collect();
        let (mut lo, mut hi, mut beta) = (0.0_f64, f64::INFINITY, 1.0_f64);
        for _ in 0..64 {
            let mut sum = 0.0;
            let mut h = 0.0;
            for j in (0..n).filter(|&j| j != i) {
                let w = (-beta * dist[j]).exp();
                sum += w;
                h += beta * dist[j] * w;
            }
            let entropy = if sum > 0.0 { sum.ln() + h / sum } else { 0.0 };
            if (entropy - target).abs() < 1e-5 {
                break;
            }
            if entropy > target {
                lo = beta;
                beta = if hi.is_finite() {
                    (beta + hi) / 2.0
                } else {
                    beta * 2.0
                };
            } else {
                hi = beta;
                beta = (beta + lo) / 2.0;
            }
        }
        let row: Vec<f64> = (0..n)
            .map(|j| if j == i { 0.0 } else { (-beta * dist[j]).exp() })
            .collect();
        let sum: f64 = row.iter().sum::<f64>().max(1e-300);
        for j in 0..n {
            p[i * n + j] = row[j] / sum;
        }
    }
    // Symmetric joint affinities.
    let mut pj = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            pj[i * n + j] = ((p[i * n + j] + p[j * n + i]) / (2.0 * n as f64)).max(1e-12);
        }
    }
    // A tiny random start, as the paper's N(0, 1e-4 I) (uniform of the same scale here).
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut y: Vec<[f64; 2]> = (0..n)
        .map(|_| [rng.random_range(-1e-4..1e-4), rng.random_range(-1e-4..1e-4)])
        .collect();
    let mut velocity = vec![[0.0; 2]; n];
    let mut q = vec![0.0; n * n];
    for it in 0..cfg.iterations {
        let exaggeration = if it < 100 { 12.0 } else { 1.0 };
        let momentum = if it < 250 { 0.5 } else { 0.8 };
        let mut qsum = 0.0;
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    let dy = [y[i][0] - y[j][0], y[i][1] - y[j][1]];
                    let w = 1.0 / (1.0 + dy[0] * dy[0] + dy[1] * dy[1]);
                    q[i * n + j] = w;
                    qsum += w;
                }
            }
        }
        for i in 0..n {
            let mut grad = [0.0; 2];
            for j in (0..n).filter(|&j| j != i) {
                let w = q[i * n + j];
                let coef = 4.0 * (exaggeration * pj[i * n + j] - w / qsum) * w;
                grad[0] += coef * (y[i][0] - y[j][0]);
                grad[1] += coef * (y[i][1] - y[j][1]);
            }
            for k in 0..2 {
                velocity[i][k] = momentum * velocity[i][k] - cfg.learning_rate * grad[k];
            }
        }
        for i in 0..n {
            y[i][0] += velocity[i][0];
            y[i][1] += velocity[i][1];
        }
    }
    let mut qsum = 0.0;
    for i in 0..n {
        for j in (0..n).filter(|&j| j != i) {
            let dy = [y[i][0] - y[j][0], y[i][1] - y[j][1]];
            qsum += 1.0 / (1.0 + dy[0] * dy[0] + dy[1] * dy[1]);
        }
    }
    let mut kl = 0.0;
    for i in 0..n {
        for j in (0..n).filter(|&j| j != i) {
            let dy = [y[i][0] - y[j][0], y[i][1] - y[j][1]];
            let qij = (1.0 / (1.0 + dy[0] * dy[0] + dy[1] * dy[1]) / qsum).max(1e-12);
            kl += pj[i * n + j] * (pj[i * n + j] / qij).ln();
        }
    }
    Ok((y, kl))
}
