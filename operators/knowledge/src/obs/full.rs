//! Full Gaussian with a Normal-Wishart prior (bnpy `GaussObsModel`).

use ndarray::{Array1, Array2, ArrayView1, ArrayView2};

use super::{CompPosterior, ObsPosterior};
use crate::error::{Error, Result};
use crate::special::{LN_2, LN_2PI, LN_PI, digamma, ln_gamma};

/// Lower Cholesky factor of a row-major D x D matrix, flattened row-major.
pub fn cholesky(d: usize, a: ArrayView1<f64>) -> Result<Array1<f64>> {
    let mut l = Array1::<f64>::zeros(d * d);
    for i in 0..d {
        for j in 0..=i {
            let mut s = a[i * d + j];
            for t in 0..j {
                s -= l[i * d + t] * l[j * d + t];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 || !s.is_finite() {
                    return Err(Error::Numerical(format!(
                        "scale matrix is not positive definite (pivot {i} = {s})"
                    )));
                }
                l[i * d + i] = s.sqrt();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    Ok(l)
}

/// `ln det` from a Cholesky factor.
pub fn logdet_from_chol(d: usize, l: ArrayView1<f64>) -> f64 {
    (0..d).map(|i| l[i * d + i].ln()).sum::<f64>() * 2.0
}

/// `c(nu, B, kappa) = -D/2 ln2pi - D(D-1)/4 ln pi - D nu/2 ln2 - sum_d lnG((nu+1-d)/2)
///  + D/2 ln kappa + nu/2 ln det B`.
pub fn cumulant(d: usize, nu: f64, kappa: f64, b: ArrayView1<f64>) -> Result<f64> {
    let l = cholesky(d, b)?;
    Ok(cumulant_from_logdet(
        d,
        nu,
        kappa,
        logdet_from_chol(d, l.view()),
    ))
}

fn cumulant_from_logdet(d: usize, nu: f64, kappa: f64, logdet_b: f64) -> f64 {
    let df = d as f64;
    let mut c = -0.5 * df * LN_2PI - 0.25 * df * (df - 1.0) * LN_PI - 0.5 * df * LN_2 * nu
        + 0.5 * df * kappa.ln()
        + 0.5 * nu * logdet_b;
    for t in 1..=d {
        c -= ln_gamma(0.5 * (nu + 1.0 - t as f64));
    }
    c
}

/// Cumulant, `E[log det Lambda]` and the Cholesky factor of B for one component.
pub fn cache(d: usize, p: &CompPosterior) -> Result<(f64, f64, Array1<f64>)> {
    let l = cholesky(d, p.scale.view())?;
    let logdet = logdet_from_chol(d, l.view());
    let c = cumulant_from_logdet(d, p.nu, p.kappa, logdet);
    let mut eld = d as f64 * LN_2 - logdet;
    for t in 1..=d {
        eld += digamma(0.5 * (p.nu + 1.0 - t as f64));
    }
    Ok((c, eld, l))
}

/// `-D/2 ln 2pi + 1/2 E[log det] - 1/2 (nu (x-m)^T B^-1 (x-m) + D / kappa)`.
pub fn log_lik(post: &ObsPosterior, x: ArrayView2<f64>) -> Array2<f64> {
    let (n, d) = x.dim();
    let k = post.k();
    let mut out = Array2::zeros((n, k));
    let mut y = vec![0.0; d];
    for j in 0..k {
        let l = post.factor.row(j);
        let m = post.m.row(j);
        let base =
            -0.5 * d as f64 * LN_2PI + 0.5 * post.e_logdet[j] - 0.5 * d as f64 / post.kappa[j];
        for (i, row) in x.outer_iter().enumerate() {
            // Forward substitution L y = x - m.
            let mut q = 0.0;
            for a in 0..d {
                let mut s = row[a] - m[a];
                for t in 0..a {
                    s -= l[a * d + t] * y[t];
                }
                y[a] = s / l[a * d + a];
                q += y[a] * y[a];
            }
            out[[i, j]] = base - 0.5 * post.nu[j] * q;
        }
    }
    out
}
