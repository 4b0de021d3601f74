#![allow(clippy::unwrap_used)]
//! The projection maths against analytic cases: eigendecomposition, PCA, ellipsoids,
//! quaternions, and the knowledge frame built from a snapshot.

use ndarray::{Array1, Array2, array};
use stellar_knowledge::{KnowledgeSnapshot, ModelKind, ObsKind};
use stellar_rerun::linalg::{quaternion_from_rotation, rotate, symmetric_eigen};
use stellar_rerun::{Ellipsoid, Error, Projection, knowledge_frame};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn close_all(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| close(*x, *y, tol))
}

#[test]
fn eigen_of_a_diagonal_matrix_is_sorted_with_positive_unit_vectors() {
    let e = symmetric_eigen(Array2::from_diag(&array![1.0, 3.0, 2.0]).view(), "m").unwrap();
    assert_eq!(e.values.to_vec(), vec![3.0, 2.0, 1.0]);
    // Columns: e1, e2, e0, each with its nonzero entry +1.
    let want = array![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    assert_eq!(e.vectors, want);
}

#[test]
fn eigen_of_a_2x2_matches_the_closed_form_and_sign_convention() {
    let e = symmetric_eigen(array![[2.0, 1.0], [1.0, 2.0]].view(), "m").unwrap();
    assert!(close(e.values[0], 3.0, 1e-12) && close(e.values[1], 1.0, 1e-12));
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // Ties in magnitude: the first entry is made positive.
    for (got, want) in e.vectors.column(0).iter().zip([h, h]) {
        assert!(close(*got, want, 1e-12), "{:?}", e.vectors);
    }
    for (got, want) in e.vectors.column(1).iter().zip([h, -h]) {
        assert!(close(*got, want, 1e-12), "{:?}", e.vectors);
    }
}

#[test]
fn eigen_of_a_dense_symmetric_matrix_diagonalises_it() {
    let n = 7;
    let a = Array2::from_shape_fn((n, n), |(i, j)| {
        let (i, j) = (i as f64, j as f64);
        (i + j).sin() + if i == j { 2.0 + i } else { 0.1 * (i * j).cos() }
    });
    let a = (&a + &a.t()) / 2.0;
    let e = symmetric_eigen(a.view(), "m").unwrap();
    let av = a.dot(&e.vectors);
    let vl = &e.vectors * &e.values.view().insert_axis(ndarray::Axis(0));
    for (x, y) in av.iter().zip(vl.iter()) {
        assert!(close(*x, *y, 1e-10), "A V != V L");
    }
    let vtv = e.vectors.t().dot(&e.vectors);
    for ((i, j), v) in vtv.indexed_iter() {
        assert!(close(*v, if i == j { 1.0 } else { 0.0 }, 1e-12));
    }
    assert!(e.values.windows(2).into_iter().all(|w| w[0] >= w[1]));
    let trace: f64 = a.diag().sum();
    assert!(close(e.values.sum(), trace, 1e-10));
}

#[test]
fn eigen_refuses_non_square_and_non_finite_input() {
    let err = symmetric_eigen(Array2::<f64>::zeros((2, 3)).view(), "cov").unwrap_err();
    assert!(
        matches!(&err, Error::Input { field, .. } if field == "cov"),
        "{err}"
    );
    let err = symmetric_eigen(array![[1.0, f64::NAN], [f64::NAN, 1.0]].view(), "cov").unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
}

/// 8 points `c + 3a u1 + 2b u2 + c3 u3`, (a, b, c3) in {-1, 1}^3: their covariance is exactly
/// 9 u1 u1' + 4 u2 u2' + u3 u3'.
fn cube(d: usize, u: &[Array1<f64>; 3], offset: &Array1<f64>) -> (Array2<f64>, Vec<[f64; 3]>) {
    let mut rows = Vec::new();
    let mut coords = Vec::new();
    for a in [-1.0, 1.0] {
        for b in [-1.0, 1.0] {
            for c in [-1.0, 1.0] {
                let x = offset + &(&u[0] * (3.0 * a)) + &(&u[1] * (2.0 * b)) + &(&u[2] * c);
                rows.extend(x.iter().copied());
                coords.push([3.0 * a, 2.0 * b, c]);
            }
        }
    }
    (Array2::from_shape_vec((8, d), rows).unwrap(), coords)
}

fn unit(d: usize, entries: &[(usize, f64)]) -> Array1<f64> {
    let mut v = Array1::zeros(d);
    for &(i, x) in entries {
        v[i] = x;
    }
    let n = v.dot(&v).sqrt();
    v / n
}

#[test]
fn pca_recovers_known_axes_variances_and_coordinates() {
    let d = 10;
    let u = [
        unit(d, &[(0, 1.0), (1, 1.0)]),
        unit(d, &[(0, 1.0), (1, -1.0)]),
        unit(d, &[(5, -1.0)]),
    ];
    let offset = Array1::from_iter((0..d).map(|i| i as f64 * 0.5 - 1.0));
    let (x, coords) = cube(d, &u, &offset);
    let p = Projection::fit(x.view()).unwrap();
    let v = p.variances();
    assert!(close(v[0], 9.0, 1e-10) && close(v[1], 4.0, 1e-10) && close(v[2], 1.0, 1e-10));
    for (m, o) in p.mean().iter().zip(offset.iter()) {
        assert!(close(*m, *o, 1e-12));
    }
    // Sign convention: u1 and u2 keep their positive first entry, u3 = -e5 becomes +e5.
    let want = [u[0].clone(), u[1].clone(), -&u[2]];
    for (i, w) in want.iter().enumerate() {
        for (got, want) in p.axes().row(i).iter().zip(w.iter()) {
            assert!(close(*got, *want, 1e-10), "axis {i}: {:?}", p.axes().row(i));
        }
    }
    let pts = p.points(x.view()).unwrap();
    for (got, [a, b, c]) in pts.iter().zip(coords) {
        let want = [a, b, -c];
        assert!(close_all(got, &want, 1e-10), "{got:?} vs {want:?}");
    }
    // Deterministic: the same latents in another order give the same axes.
    let mut rev = x.clone();
    rev.invert_axis(ndarray::Axis(0));
    let q = Projection::fit(rev.view()).unwrap();
    for (a, b) in p.axes().iter().zip(q.axes().iter()) {
        assert!(close(*a, *b, 1e-10));
    }
}

#[test]
fn pca_of_two_dimensional_latents_pads_the_third_axis_with_zeros() {
    let x = array![[0.0, 0.0], [4.0, 0.0], [0.0, 1.0], [4.0, 1.0]];
    let p = Projection::fit(x.view()).unwrap();
    assert_eq!(p.axes().row(2).to_vec(), vec![0.0, 0.0]);
    assert!(close(p.variances()[0], 4.0, 1e-12) && close(p.variances()[1], 0.25, 1e-12));
    let pt = p.point(array![4.0, 1.0].view()).unwrap();
    assert!(close(pt[0], 2.0, 1e-12) && close(pt[1], 0.5, 1e-12) && pt[2] == 0.0);
}

#[test]
fn pca_refuses_empty_and_non_finite_latents_naming_the_row() {
    assert!(Projection::fit(Array2::<f64>::zeros((0, 10)).view()).is_err());
    let mut x = Array2::<f64>::zeros((3, 4));
    x[[2, 1]] = f64::INFINITY;
    let err = Projection::fit(x.view()).unwrap_err();
    assert!(err.to_string().contains("row 2"), "{err}");
    let p = Projection::fit(Array2::<f64>::zeros((2, 4)).view()).unwrap();
    let err = p.point(Array1::zeros(3).view()).unwrap_err();
    assert!(err.to_string().contains("dimension 3"), "{err}");
}

#[test]
fn quaternion_of_a_quarter_turn_about_z() {
    let r = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    let q = quaternion_from_rotation(&r);
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!(close_all(&q, &[0.0, 0.0, s, s], 1e-12), "{q:?}");
    let v = rotate(q, [1.0, 0.0, 0.0]);
    assert!(close_all(&v, &[0.0, 1.0, 0.0], 1e-12), "{v:?}");
    // The half-turn branches (trace <= 0).
    for r in [
        [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]],
    ] {
        let q = quaternion_from_rotation(&r);
        for (i, col) in (0..3).map(|j| [r[0][j], r[1][j], r[2][j]]).enumerate() {
            let mut e = [0.0; 3];
            e[i] = 1.0;
            let got = rotate(q, e);
            assert!(close_all(&got, &col, 1e-12), "{r:?}: {got:?}");
        }
    }
}

/// Sigma = R diag(9, 4, 1, 7) R' in 4-D, R a 30 degree turn in the (e0, e1) plane, seen
/// through the axes e0, e1, e2: the 2-sigma ellipsoid has half-sizes 6, 4, 2 and its long axis
/// along (cos 30, sin 30, 0).
#[test]
fn ellipsoid_of_a_rotated_gaussian_has_the_analytic_axes() {
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let mut r = Array2::<f64>::eye(4);
    r[[0, 0]] = c;
    r[[0, 1]] = -s;
    r[[1, 0]] = s;
    r[[1, 1]] = c;
    let sigma = r
        .dot(&Array2::from_diag(&array![9.0, 4.0, 1.0, 7.0]))
        .dot(&r.t());
    let mean = array![1.0, 1.0, 1.0, 1.0];
    let axes = array![
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0]
    ];
    let p = Projection::from_axes(mean, axes).unwrap();
    let mu = array![2.0, 3.0, 4.0, 5.0];
    let e = Ellipsoid::of_gaussian(&p, mu.view(), sigma.view(), 2.0).unwrap();
    for (got, want) in e.half_sizes.iter().zip([6.0, 4.0, 2.0]) {
        assert!(close(*got, want, 1e-10), "{:?}", e.half_sizes);
    }
    assert_eq!(e.center, [1.0, 2.0, 3.0]);
    let qn: f64 = e.quaternion.iter().map(|x| x * x).sum();
    assert!(close(qn, 1.0, 1e-12));
    let long = rotate(e.quaternion, [1.0, 0.0, 0.0]);
    let dot = long[0] * c + long[1] * s;
    assert!(close(dot.abs(), 1.0, 1e-10), "long axis {long:?}");
    // The ellipsoid reproduces P Sigma P' exactly: R_q diag((h / 2)^2) R_q'.
    let cols: Vec<[f64; 3]> = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        .into_iter()
        .map(|v| rotate(e.quaternion, v))
        .collect();
    let s3 = p.covariance(sigma.view()).unwrap();
    for i in 0..3 {
        for j in 0..3 {
            let back: f64 = (0..3)
                .map(|k| cols[k][i] * cols[k][j] * (e.half_sizes[k] / 2.0).powi(2))
                .sum();
            assert!(
                close(back, s3[[i, j]], 1e-10),
                "({i},{j}) {back} vs {}",
                s3[[i, j]]
            );
        }
    }
}

fn snapshot(means: Vec<Vec<f64>>, variances: Vec<Vec<f64>>) -> KnowledgeSnapshot {
    let k = means.len();
    let d = means[0].len();
    KnowledgeSnapshot {
        format: stellar_knowledge::snapshot::SNAPSHOT_FORMAT,
        version: 1,
        model: ModelKind::Dpmm,
        obs: ObsKind::Diag,
        k,
        d,
        counts: vec![10.0; k],
        means,
        variances,
        covariances: None,
        weights: vec![0.9 / k as f64; k],
        elbo: None,
        ids: Vec::new(),
        slots: Vec::new(),
    }
}

#[test]
fn knowledge_frame_assigns_latents_and_places_component_ellipsoids() {
    let d = 10;
    let m0: Vec<f64> = (0..d).map(|i| if i == 0 { -5.0 } else { 0.0 }).collect();
    let m1: Vec<f64> = (0..d).map(|i| if i == 0 { 5.0 } else { 0.0 }).collect();
    let snap = snapshot(
        vec![m0.clone(), m1.clone()],
        vec![vec![0.25; d], vec![1.0; d]],
    );
    // Latents near each mean, the first three from task 0, the last three from task 1.
    let mut rows = Vec::new();
    for (m, jitter) in [
        (&m0, 0.1),
        (&m0, -0.1),
        (&m0, 0.2),
        (&m1, 0.1),
        (&m1, -0.2),
        (&m1, 0.3),
    ] {
        let mut r = m.clone();
        r[1] += jitter;
        r[2] -= jitter / 2.0;
        rows.extend(r);
    }
    let x = Array2::from_shape_vec((6, d), rows).unwrap();
    let tasks = [0, 0, 0, 1, 1, 1];
    let f = knowledge_frame(x.view(), &tasks, &snap, 2.0).unwrap();
    assert_eq!(f.components, vec![0, 0, 0, 1, 1, 1]);
    assert_eq!(f.tasks, tasks.to_vec());
    assert_eq!(f.ellipsoids.len(), 2);
    // The first principal axis is e0 (the means are 10 apart along it): the centres are
    // -5 and +5 along it around the latents' mean, as the points are.
    let mean0 = f.projection.mean()[0];
    assert!(close(f.ellipsoids[0].center[0], -5.0 - mean0, 1e-9));
    assert!(close(f.ellipsoids[1].center[0], 5.0 - mean0, 1e-9));
    for (pt, row) in f.points.iter().zip(x.outer_iter()) {
        assert!(close(pt[0], row[0] - mean0, 1e-9));
    }
    // Isotropic components: every half-size is 2 sigma.
    for h in f.ellipsoids[0].half_sizes {
        assert!(close(h, 2.0 * 0.5, 1e-9));
    }
    for h in f.ellipsoids[1].half_sizes {
        assert!(close(h, 2.0, 1e-9));
    }
    assert_eq!(f.weights, vec![0.45, 0.45]);
}

#[test]
fn knowledge_frame_refuses_mismatched_inputs() {
    let snap = snapshot(vec![vec![0.0; 4]], vec![vec![1.0; 4]]);
    let x = Array2::<f64>::zeros((3, 4));
    let err = knowledge_frame(x.view(), &[0, 0], &snap, 2.0).unwrap_err();
    assert!(err.to_string().contains("latent tasks"), "{err}");
    let x5 = Array2::<f64>::zeros((2, 5));
    let err = knowledge_frame(x5.view(), &[0, 0], &snap, 2.0).unwrap_err();
    assert!(err.to_string().contains("knowledge snapshot"), "{err}");
    let mut bad = snap.clone();
    bad.variances[0][1] = -1.0;
    let err = knowledge_frame(x.view(), &[0, 0, 0], &bad, 2.0).unwrap_err();
    assert!(err.to_string().contains("variances"), "{err}");
}
