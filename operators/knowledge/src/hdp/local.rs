//! The HDP's local step for one group (document), exactly as bnpy's
//! `LocalStepSingleDoc.calcLocalParams_SingleDoc` with `initDocTopicCountLP =
//! 'setDocProbsToEGlobalProbs'` (memoVB's default) and `LocalStepManyDocs.updateLPWithResp`.
//!
//! With `L_nk = exp(E[log N(z_n | topic k)] - max_k ...)` and the prior `alpha E[beta_k]`
//! from the shared sticks, it alternates
//!
//! ```text
//! P_k  = exp(psi(N_k + alpha E[beta_k]))          (exp E[log pi_k] up to a constant)
//! s_n  = sum_k L_nk P_k
//! N_k  = P_k sum_n L_nk / s_n                     (the doc-topic counts)
//! ```
//!
//! (the first `P` is `alpha E[beta]` itself), checking every fifth iteration whether the counts
//! moved by less than the threshold; then `r_nk = L_nk P_k / s_n` (floored at 1e-300) and
//! `q(pi) = Dir(theta)`, `theta_k = N_k + alpha E[beta_k]`, `theta_rem = alpha E[beta_rem]`.

use ndarray::{Array1, Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::special::digamma;

/// bnpy's floor on the HDP's responsibilities (`np.maximum(resp, 1e-300)`).
pub const HDP_RESP_FLOOR: f64 = 1e-300;

/// Local parameters of one group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupLocal {
    /// Responsibilities `r_nk`, N_d x K.
    pub resp: Array2<f64>,
    /// Doc-topic counts `N_dk = sum_n r_nk`, length K.
    pub doc_topic_count: Array1<f64>,
    /// `theta_k = N_dk + alpha E[beta_k]`, length K.
    pub theta: Array1<f64>,
    /// `theta_rem = alpha E[beta_rem]`.
    pub theta_rem: f64,
    /// `alpha E[beta_k]` the step used (merge terms need it).
    pub alpha_ebeta: Array1<f64>,
    /// Index of the iteration the step stopped at (bnpy's `Info['iter']`).
    pub iters: usize,
    /// The last convergence check's `max_k |N_k - N_k,prev|` (bnpy's `Info['maxDiff']`).
    pub max_diff: f64,
}

impl GroupLocal {
    /// `psi(sum_k theta_k + theta_rem)`.
    pub fn digamma_sum_theta(&self) -> f64 {
        digamma(self.theta.sum() + self.theta_rem)
    }

    /// `E[log pi_k] = psi(theta_k) - psi(sum theta + theta_rem)`, length K.
    pub fn elog_pi(&self) -> Array1<f64> {
        let dst = self.digamma_sum_theta();
        self.theta.mapv(|t| digamma(t) - dst)
    }

    /// `E[log pi_rem]`.
    pub fn elog_pi_rem(&self) -> f64 {
        digamma(self.theta_rem) - self.digamma_sum_theta()
    }

    /// `E[pi_k] = theta_k / (sum theta + theta_rem)`, length K (sums to just under 1).
    pub fn expected_pi(&self) -> Array1<f64> {
        let s = self.theta.sum() + self.theta_rem;
        self.theta.mapv(|t| t / s)
    }

    /// Components `b` folded into `a` and removed (bnpy's `applyHardMergePairToLP`).
    pub fn merged(&self, a: usize, b: usize) -> Self {
        let keep: Vec<usize> = (0..self.theta.len()).filter(|&k| k != b).collect();
        let mut out = self.clone();
        let mut resp = self.resp.clone();
        for n in 0..resp.nrows() {
            resp[[n, a]] += self.resp[[n, b]];
        }
        out.resp = resp.select(ndarray::Axis(1), &keep);
        let fold = |v: &Array1<f64>| {
            let mut v = v.clone();
            v[a] += v[b];
            v.select(ndarray::Axis(0), &keep)
        };
        out.doc_topic_count = fold(&self.doc_topic_count);
        out.theta = fold(&self.theta);
        out.alpha_ebeta = fold(&self.alpha_ebeta);
        out
    }

    /// Only components `keep`, in that order (pruning empty topics).
    pub fn select(&self, keep: &[usize]) -> Self {
        let ax0 = ndarray::Axis(0);
        Self {
            resp: self.resp.select(ndarray::Axis(1), keep),
            doc_topic_count: self.doc_topic_count.select(ax0, keep),
            theta: self.theta.select(ax0, keep),
            alpha_ebeta: self.alpha_ebeta.select(ax0, keep),
            ..self.clone()
        }
    }

    /// `extra` empty components appended (prior mass `alpha_ebeta_extra` each is set by the
    /// caller's next local step; here zero counts and the given prior).
    pub fn with_extra(&self, extra: &[f64]) -> Self {
        let k = self.theta.len();
        let e = extra.len();
        let mut resp = Array2::from_elem((self.resp.nrows(), k + e), HDP_RESP_FLOOR);
        resp.slice_mut(ndarray::s![.., ..k]).assign(&self.resp);
        let ext = |v: &Array1<f64>, tail: &[f64]| {
            v.iter()
                .copied()
                .chain(tail.iter().copied())
                .collect::<Array1<f64>>()
        };
        let zeros = vec![0.0; e];
        Self {
            resp,
            doc_topic_count: ext(&self.doc_topic_count, &zeros),
            theta: ext(&self.theta, extra),
            alpha_ebeta: ext(&self.alpha_ebeta, extra),
            ..self.clone()
        }
    }
}

/// The local step of one group from its expected log-likelihoods `loglik` (N_d x K) and the
/// shared prior `alpha E[beta]` (active topics) and `alpha E[beta_rem]`.
pub fn local_step(
    loglik: ArrayView2<f64>,
    alpha_ebeta: &[f64],
    alpha_ebeta_rem: f64,
    max_iters: usize,
    conv_thr: f64,
) -> GroupLocal {
    let (n, k) = loglik.dim();
    // Lik = exp(E_log_soft_ev - row max).
    let mut lik = loglik.to_owned();
    for mut row in lik.outer_iter_mut() {
        let mx = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        row.mapv_inplace(|v| (v - mx).exp());
    }
    let mut prob: Vec<f64> = alpha_ebeta.to_vec();
    let mut sum_resp = vec![0.0; n];
    let mut dtc = vec![0.0; k];
    let update = |prob: &[f64], sum_resp: &mut [f64], dtc: &mut [f64]| {
        for (i, row) in lik.outer_iter().enumerate() {
            sum_resp[i] = row.iter().zip(prob).map(|(l, p)| l * p).sum();
        }
        for (j, d) in dtc.iter_mut().enumerate() {
            let mut s = 0.0;
            for i in 0..n {
                s += lik[[i, j]] / sum_resp[i];
            }
            *d = s * prob[j];
        }
    };
    update(&prob, &mut sum_resp, &mut dtc);
    let mut prev = dtc.clone();
    let mut max_diff = f64::NAN;
    let mut iters = 0;
    for it in 0..max_iters {
        iters = it;
        for (p, (&d, &a)) in prob.iter_mut().zip(dtc.iter().zip(alpha_ebeta)) {
            *p = digamma(d + a).exp();
        }
        update(&prob, &mut sum_resp, &mut dtc);
        if it % 5 == 0 {
            max_diff = dtc
                .iter()
                .zip(&prev)
                .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()));
            if max_diff < conv_thr {
                break;
            }
        }
        prev.copy_from_slice(&dtc);
    }
    let mut resp = lik;
    for (i, mut row) in resp.outer_iter_mut().enumerate() {
        for (v, p) in row.iter_mut().zip(&prob) {
            *v = (*v * p / sum_resp[i]).max(HDP_RESP_FLOOR);
        }
    }
    let dtc = Array1::from(dtc);
    let ab = Array1::from(alpha_ebeta.to_vec());
    GroupLocal {
        resp,
        theta: &dtc + &ab,
        doc_topic_count: dtc,
        theta_rem: alpha_ebeta_rem,
        alpha_ebeta: ab,
        iters,
        max_diff,
    }
}

/// bnpy's `initLPFromResp`: local parameters from given responsibilities, with the uniform
/// prior bnpy uses there (`E[beta_rem] = min(0.1, 1/K^2)`, the rest split evenly).
pub fn from_resp(resp: Array2<f64>, alpha: f64) -> GroupLocal {
    let k = resp.ncols();
    let rem = (1.0 / (k * k) as f64).min(0.1);
    let ab = Array1::from_elem(k, alpha * (1.0 - rem) / k as f64);
    let dtc = resp.sum_axis(ndarray::Axis(0));
    GroupLocal {
        theta: &dtc + &ab,
        doc_topic_count: dtc,
        theta_rem: alpha * rem,
        alpha_ebeta: ab,
        resp,
        iters: 0,
        max_diff: 0.0,
    }
}
