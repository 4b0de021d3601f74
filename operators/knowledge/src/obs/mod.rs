//! Gaussian observation models with conjugate priors, parameterised exactly as bnpy's
//! `DiagGaussObsModel` (Normal-Gamma per dimension) and `GaussObsModel` (Normal-Wishart).
//!
//! Prior: mean 0, `kappa0`, `nu0 = D + 2`, and ECovMat = 'eye' scaled by sF, so that
//! `E[Sigma] = sF * I`: `beta0 = sF * (nu0 - 2)` per dimension (diagonal) or
//! `B0 = sF * (nu0 - D - 1) * I` (full).

pub mod diag;
pub mod full;

use ndarray::{Array1, Array2, ArrayView1, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::config::ObsKind;
use crate::error::Result;
use crate::special::LN_2PI;
use crate::summary::Summary;

/// Conjugate prior of every component.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prior {
    /// Diagonal or full.
    pub kind: ObsKind,
    /// Dimension D.
    pub d: usize,
    /// Degrees of freedom nu0 (= D + 2).
    pub nu: f64,
    /// Precision scale of the mean, kappa0.
    pub kappa: f64,
    /// Prior mean m0 (zeros).
    pub m: Array1<f64>,
    /// beta0 (length D, diagonal) or B0 flattened row-major (length D*D, full).
    pub scale: Array1<f64>,
}

impl Prior {
    /// bnpy's default prior: `m0 = 0`, `nu0 = D + 2`, `E[Sigma] = sF * I`.
    pub fn new(kind: ObsKind, d: usize, sf: f64, kappa0: f64) -> Self {
        let nu = d as f64 + 2.0;
        let scale = match kind {
            ObsKind::Diag => Array1::from_elem(d, sf * (nu - 2.0)),
            ObsKind::Full => {
                let mut b = Array1::zeros(d * d);
                for i in 0..d {
                    b[i * d + i] = sf * (nu - d as f64 - 1.0);
                }
                b
            }
        };
        Self {
            kind,
            d,
            nu,
            kappa: kappa0.max(1e-8),
            m: Array1::zeros(d),
            scale,
        }
    }

    /// Cumulant (log normaliser) of the prior, bnpy's `c_Func(Prior)`.
    pub fn cumulant(&self) -> Result<f64> {
        match self.kind {
            ObsKind::Diag => Ok(diag::cumulant(self.nu, self.kappa, self.scale.view())),
            ObsKind::Full => full::cumulant(self.d, self.nu, self.kappa, self.scale.view()),
        }
    }
}

/// Posterior parameters of one component, `q(mu_k, Lambda_k)`.
#[derive(Clone, Debug, PartialEq)]
pub struct CompPosterior {
    /// Degrees of freedom.
    pub nu: f64,
    /// Mean precision scale.
    pub kappa: f64,
    /// Mean, length D.
    pub m: Array1<f64>,
    /// beta (diagonal) or B flattened (full).
    pub scale: Array1<f64>,
}

/// Posterior update for one component from its statistics (count, sum, second moment).
pub fn comp_posterior(
    prior: &Prior,
    n: f64,
    sx: ArrayView1<f64>,
    sxx: ArrayView1<f64>,
) -> CompPosterior {
    let nu = prior.nu + n;
    let kappa = prior.kappa + n;
    let m = (&prior.m * prior.kappa + sx) / kappa;
    let scale = match prior.kind {
        ObsKind::Diag => {
            // beta = beta0 + Sxx + kappa0 m0^2 - kappa m^2
            &prior.scale + &sxx + &(prior.m.mapv(|v| v * v) * prior.kappa)
                - &(m.mapv(|v| v * v) * kappa)
        }
        ObsKind::Full => {
            let d = prior.d;
            let mut b = &prior.scale + &sxx;
            for i in 0..d {
                for j in 0..d {
                    b[i * d + j] += prior.kappa * prior.m[i] * prior.m[j] - kappa * m[i] * m[j];
                }
            }
            b
        }
    };
    CompPosterior {
        nu,
        kappa,
        m,
        scale,
    }
}

/// Cumulant of one component's posterior (bnpy's `c_Func`).
pub fn comp_cumulant(prior: &Prior, post: &CompPosterior) -> Result<f64> {
    match prior.kind {
        ObsKind::Diag => Ok(diag::cumulant(post.nu, post.kappa, post.scale.view())),
        ObsKind::Full => full::cumulant(prior.d, post.nu, post.kappa, post.scale.view()),
    }
}

/// Posterior of all K components plus what the local step needs, precomputed.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsPosterior {
    /// Diagonal or full.
    pub kind: ObsKind,
    /// Dimension D.
    pub d: usize,
    /// nu_k, length K.
    pub nu: Array1<f64>,
    /// kappa_k, length K.
    pub kappa: Array1<f64>,
    /// m_k, K x D.
    pub m: Array2<f64>,
    /// beta_k (K x D) or B_k flattened (K x D*D).
    pub scale: Array2<f64>,
    /// Cumulant c(post_k), length K.
    pub cumulant: Array1<f64>,
    /// E[log det Lambda_k], length K.
    pub e_logdet: Array1<f64>,
    /// Diagonal: nu_k / beta_kd (K x D). Full: lower Cholesky factor of B_k (K x D*D).
    pub factor: Array2<f64>,
}

impl ObsPosterior {
    /// Global step of the observation model: every component's posterior from its statistics.
    pub fn from_summary(prior: &Prior, ss: &Summary) -> Result<Self> {
        let k = ss.k();
        let d = prior.d;
        let w = ss.xx.ncols();
        let mut out = Self {
            kind: prior.kind,
            d,
            nu: Array1::zeros(k),
            kappa: Array1::zeros(k),
            m: Array2::zeros((k, d)),
            scale: Array2::zeros((k, w)),
            cumulant: Array1::zeros(k),
            e_logdet: Array1::zeros(k),
            factor: Array2::zeros((k, w)),
        };
        for j in 0..k {
            let p = comp_posterior(prior, ss.n[j], ss.x.row(j), ss.xx.row(j));
            let (c, eld, fac) = match prior.kind {
                ObsKind::Diag => diag::cache(&p),
                ObsKind::Full => full::cache(d, &p)?,
            };
            out.nu[j] = p.nu;
            out.kappa[j] = p.kappa;
            out.m.row_mut(j).assign(&p.m);
            out.scale.row_mut(j).assign(&p.scale);
            out.cumulant[j] = c;
            out.e_logdet[j] = eld;
            out.factor.row_mut(j).assign(&fac);
        }
        Ok(out)
    }

    /// Number of components.
    pub fn k(&self) -> usize {
        self.nu.len()
    }

    /// Expected log-likelihood `E_q[log N(x_n | mu_k, Lambda_k^-1)]`, N x K (bnpy's
    /// `E_log_soft_ev`).
    pub fn log_lik(&self, x: ArrayView2<f64>) -> Array2<f64> {
        match self.kind {
            ObsKind::Diag => diag::log_lik(self, x),
            ObsKind::Full => full::log_lik(self, x),
        }
    }

    /// Data term of the ELBO: `sum_k [c(prior) - c(post_k)] - N D/2 ln 2 pi` (bnpy's
    /// `calcELBO_Memoized` right after the global step).
    pub fn elbo_data(&self, prior: &Prior, ss: &Summary) -> Result<f64> {
        let c0 = prior.cumulant()?;
        let mut l = 0.0;
        for j in 0..self.k() {
            l += c0 - self.cumulant[j];
        }
        Ok(l - 0.5 * self.d as f64 * LN_2PI * ss.total())
    }

    /// E[Sigma_k] diagonal, K x D (`beta / (nu - 2)` or `diag(B) / (nu - D - 1)`).
    pub fn expected_variances(&self) -> Array2<f64> {
        let k = self.k();
        let d = self.d;
        let mut v = Array2::zeros((k, d));
        for j in 0..k {
            for a in 0..d {
                v[[j, a]] = match self.kind {
                    ObsKind::Diag => self.scale[[j, a]] / (self.nu[j] - 2.0),
                    ObsKind::Full => self.scale[[j, a * d + a]] / (self.nu[j] - d as f64 - 1.0),
                };
            }
        }
        v
    }

    /// E[Sigma_k] in full, K x D*D (diagonal model: zeros off the diagonal).
    pub fn expected_covariances(&self) -> Array2<f64> {
        let k = self.k();
        let d = self.d;
        let mut v = Array2::zeros((k, d * d));
        for j in 0..k {
            match self.kind {
                ObsKind::Diag => {
                    for a in 0..d {
                        v[[j, a * d + a]] = self.scale[[j, a]] / (self.nu[j] - 2.0);
                    }
                }
                ObsKind::Full => {
                    let den = self.nu[j] - d as f64 - 1.0;
                    for t in 0..d * d {
                        v[[j, t]] = self.scale[[j, t]] / den;
                    }
                }
            }
        }
        v
    }
}
