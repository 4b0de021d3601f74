//! t-SNE keeps apart what is apart and reaches a small KL divergence.
#![allow(clippy::unwrap_used)]

use stellar_report::{TsneConfig, tsne};

/// Three tight clusters in 8-D, far from one another (a deterministic pseudo-random spread).
fn clusters() -> (Vec<Vec<f64>>, Vec<usize>) {
    let mut points = Vec::new();
    let mut labels = Vec::new();
    let mut state = 7u64;
    let mut noise = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.2
    };
    for c in 0..3 {
        for _ in 0..30 {
            points.push(
                (0..8)
                    .map(|d| if d == c { 10.0 } else { 0.0 } + noise())
                    .collect(),
            );
            labels.push(c);
        }
    }
    (points, labels)
}

#[test]
fn separated_clusters_stay_separated_in_the_map() {
    let (points, labels) = clusters();
    let (map, kl) = tsne(&points, &TsneConfig::default()).unwrap();
    assert_eq!(map.len(), points.len());
    assert!(kl.is_finite() && kl < 1.0, "KL {kl}");
    // Every point's nearest neighbour in the map is of its own cluster.
    let d = |a: &[f64; 2], b: &[f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    for i in 0..map.len() {
        let nearest = (0..map.len())
            .filter(|&j| j != i)
            .min_by(|&a, &b| d(&map[i], &map[a]).total_cmp(&d(&map[i], &map[b])))
            .unwrap();
        assert_eq!(labels[nearest], labels[i], "point {i}");
    }
    // Deterministic for a seed.
    let (again, _) = tsne(&points, &TsneConfig::default()).unwrap();
    assert_eq!(map, again);
}

#[test]
fn too_few_or_ragged_points_are_refused() {
    assert!(tsne(&[vec![0.0], vec![1.0]], &TsneConfig::default()).is_err());
    let ragged = vec![vec![0.0, 1.0], vec![1.0], vec![2.0, 0.0], vec![3.0, 3.0]];
    let err = tsne(&ragged, &TsneConfig::default()).unwrap_err();
    assert!(err.to_string().contains("tsne"), "{err}");
    let nan = vec![vec![0.0], vec![f64::NAN], vec![2.0], vec![3.0]];
    assert!(tsne(&nan, &TsneConfig::default()).is_err());
}
