//! Diagonal Gaussian with a Normal-Gamma prior per dimension (bnpy `DiagGaussObsModel`).

use ndarray::{Array1, Array2, ArrayView1, ArrayView2};

use super::{CompPosterior, ObsPosterior};
use crate::special::{LN_2, LN_2PI, digamma, ln_gamma};

/// `c(nu, beta, kappa) = sum_d [-ln(2 pi)/2 - nu ln2 /2 - lnG(nu/2) + ln(kappa)/2 + nu ln(beta_d)/2]`.
pub fn cumulant(nu: f64, kappa: f64, beta: ArrayView1<f64>) -> f64 {
    let per_dim = -0.5 * LN_2PI - 0.5 * LN_2 * nu - ln_gamma(0.5 * nu) + 0.5 * kappa.ln();
    beta.iter().map(|&b| per_dim + 0.5 * nu * b.ln()).sum()
}

/// Cumulant, `sum_d E[log lambda_d]` and the precisions `nu / beta_d` of one component.
pub fn cache(p: &CompPosterior) -> (f64, f64, Array1<f64>) {
    let c = cumulant(p.nu, p.kappa, p.scale.view());
    let psi = digamma(0.5 * p.nu);
    let eld = p.scale.iter().map(|&b| LN_2 - b.ln() + psi).sum();
    let prec = p.scale.mapv(|b| p.nu / b);
    (c, eld, prec)
}

/// `-D/2 ln 2pi + 1/2 E[log det] - 1/2 (sum_d nu/beta_d (x_d - m_d)^2 + D / kappa)`.
pub fn log_lik(post: &ObsPosterior, x: ArrayView2<f64>) -> Array2<f64> {
    let (n, d) = x.dim();
    let k = post.k();
    let mut out = Array2::zeros((n, k));
    let mut base = Vec::with_capacity(k);
    for j in 0..k {
        base.push(
            -0.5 * d as f64 * LN_2PI + 0.5 * post.e_logdet[j] - 0.5 * d as f64 / post.kappa[j],
        );
    }
    let m = post.m.as_standard_layout();
    let prec = post.factor.as_standard_layout();
    let (m_s, p_s) = (m.as_slice().unwrap_or(&[]), prec.as_slice().unwrap_or(&[]));
    for (i, row) in x.outer_iter().enumerate() {
        let xr: Vec<f64> = row.iter().copied().collect();
        let mut o = out.row_mut(i);
        for j in 0..k {
            let mj = &m_s[j * d..(j + 1) * d];
            let pj = &p_s[j * d..(j + 1) * d];
            let mut dist = 0.0;
            for a in 0..d {
                let t = xr[a] - mj[a];
                dist += pj[a] * t * t;
            }
            o[j] = base[j] - 0.5 * dist;
        }
    }
    out
}
