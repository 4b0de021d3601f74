//! Seeded k-means++ and Lloyd iterations: how birth moves split a component's points into
//! fresh candidate components (bnpy's birth proposals do the same on a target's data).

use ndarray::ArrayView2;
use rand::Rng;

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Clusters the rows of `x` into at most `k` groups; returns a label per row and the centres.
pub fn kmeans<R: Rng>(
    x: ArrayView2<f64>,
    k: usize,
    iters: usize,
    rng: &mut R,
) -> (Vec<usize>, Vec<Vec<f64>>) {
    let n = x.nrows();
    let rows: Vec<Vec<f64>> = x.outer_iter().map(|r| r.to_vec()).collect();
    if n == 0 || k == 0 {
        return (vec![0; n], Vec::new());
    }
    let k = k.min(n);
    // k-means++ seeding.
    let mut centres: Vec<Vec<f64>> = vec![rows[rng.random_range(0..n)].clone()];
    let mut d2: Vec<f64> = rows.iter().map(|r| sq_dist(r, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        if total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            break;
        }
        let mut u = rng.random::<f64>() * total;
        let mut pick = n - 1;
        for (i, &w) in d2.iter().enumerate() {
            if u < w {
                pick = i;
                break;
            }
            u -= w;
        }
        centres.push(rows[pick].clone());
        let c = centres.len() - 1;
        for (i, r) in rows.iter().enumerate() {
            d2[i] = d2[i].min(sq_dist(r, &centres[c]));
        }
    }
    let mut labels = vec![0usize; n];
    for _ in 0..iters.max(1) {
        let mut changed = false;
        for (i, r) in rows.iter().enumerate() {
            let mut best = (f64::INFINITY, 0usize);
            for (c, ctr) in centres.iter().enumerate() {
                let dd = sq_dist(r, ctr);
                if dd < best.0 {
                    best = (dd, c);
                }
            }
            if labels[i] != best.1 {
                labels[i] = best.1;
                changed = true;
            }
        }
        let d = x.ncols();
        let mut sums = vec![vec![0.0; d]; centres.len()];
        let mut counts = vec![0usize; centres.len()];
        for (i, r) in rows.iter().enumerate() {
            counts[labels[i]] += 1;
            for (s, v) in sums[labels[i]].iter_mut().zip(r) {
                *s += v;
            }
        }
        for (c, ctr) in centres.iter_mut().enumerate() {
            if counts[c] > 0 {
                for (t, s) in ctr.iter_mut().zip(&sums[c]) {
                    *t = s / counts[c] as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    (labels, centres)
}

/// Relabels so that every cluster has at least `min_size` rows: clusters below it are dissolved
/// into the nearest surviving centre. Returns labels in `0..kept` (None if fewer than 2 survive).
pub fn enforce_min_size(
    x: ArrayView2<f64>,
    labels: &[usize],
    centres: &[Vec<f64>],
    min_size: usize,
) -> Option<(Vec<usize>, usize)> {
    let mut counts = vec![0usize; centres.len()];
    for &l in labels {
        counts[l] += 1;
    }
    let kept: Vec<usize> = (0..centres.len())
        .filter(|&c| counts[c] >= min_size)
        .collect();
    if kept.len() < 2 {
        return None;
    }
    let mut new_id = vec![usize::MAX; centres.len()];
    for (i, &c) in kept.iter().enumerate() {
        new_id[c] = i;
    }
    let out = labels
        .iter()
        .zip(x.outer_iter())
        .map(|(&l, row)| {
            if new_id[l] != usize::MAX {
                return new_id[l];
            }
            let r = row.to_vec();
            let mut best = (f64::INFINITY, 0usize);
            for (i, &c) in kept.iter().enumerate() {
                let dd = sq_dist(&r, &centres[c]);
                if dd < best.0 {
                    best = (dd, i);
                }
            }
            best.1
        })
        .collect();
    Some((out, kept.len()))
}
