//! The DP mixture's allocation model: stick-breaking `u_k ~ Beta(gamma1, gamma0)`,
//! `pi_k = u_k prod_{l<k} (1 - u_l)` (paper Appendix B.1; bnpy `DPMixtureModel`).

use ndarray::Array1;
use serde::{Deserialize, Serialize};

use crate::special::{c_beta, digamma};

/// Posterior of the sticks, `q(u_k) = Beta(eta1_k, eta0_k)`, and its expectations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sticks {
    /// eta1_k = gamma1 + N_k.
    pub eta1: Array1<f64>,
    /// eta0_k = gamma0 + sum_{l>k} N_l.
    pub eta0: Array1<f64>,
    /// E[log beta_k] = E[log u_k] + sum_{l<k} E[log(1 - u_l)] (no leftover component).
    pub elogbeta: Array1<f64>,
}

impl Sticks {
    /// Global step of the allocation model from the counts N_k.
    pub fn from_counts(n: &Array1<f64>, gamma1: f64, gamma0: f64) -> Self {
        let k = n.len();
        let mut eta1 = Array1::zeros(k);
        let mut eta0 = Array1::zeros(k);
        let mut tail = 0.0;
        for j in (0..k).rev() {
            eta1[j] = gamma1 + n[j];
            eta0[j] = gamma0 + tail;
            tail += n[j];
        }
        Self::from_eta(eta1, eta0)
    }

    /// Sticks from given Beta parameters.
    pub fn from_eta(eta1: Array1<f64>, eta0: Array1<f64>) -> Self {
        let k = eta1.len();
        let mut elogbeta = Array1::zeros(k);
        let mut acc = 0.0;
        for j in 0..k {
            let dsum = digamma(eta1[j] + eta0[j]);
            elogbeta[j] = digamma(eta1[j]) - dsum + acc;
            acc += digamma(eta0[j]) - dsum;
        }
        Self {
            eta1,
            eta0,
            elogbeta,
        }
    }

    /// Number of components.
    pub fn k(&self) -> usize {
        self.eta1.len()
    }

    /// `L_alloc = K c_B(gamma1, gamma0) - sum_k c_B(eta1_k, eta0_k)` (valid right after the
    /// global step, where the linear terms in E[log u] cancel).
    pub fn l_alloc(&self, gamma1: f64, gamma0: f64) -> f64 {
        let prior = c_beta(gamma1, gamma0);
        let mut l = self.k() as f64 * prior;
        for j in 0..self.k() {
            l -= c_beta(self.eta1[j], self.eta0[j]);
        }
        l
    }

    /// `E[pi_k] = E[u_k] prod_{l<k} E[1 - u_l]` (the q(u_k) are independent).
    pub fn expected_weights(&self) -> Array1<f64> {
        let k = self.k();
        let mut w = Array1::zeros(k);
        let mut rest = 1.0;
        for j in 0..k {
            let s = self.eta1[j] + self.eta0[j];
            w[j] = rest * self.eta1[j] / s;
            rest *= self.eta0[j] / s;
        }
        w
    }
}

/// `L_alloc` of counts `n` without building the sticks: used to screen merges and reorders.
pub fn l_alloc_of_counts(n: &[f64], gamma1: f64, gamma0: f64) -> f64 {
    let prior = c_beta(gamma1, gamma0);
    let mut tail = 0.0;
    let mut l = 0.0;
    for &nk in n.iter().rev() {
        l += prior - c_beta(gamma1 + nk, gamma0 + tail);
        tail += nk;
    }
    l
}
