//! The HDP's top-level sticks as bnpy's `HDPTopicModel` keeps them: `q(u_k) = Beta(rho_k
//! omega_k, (1 - rho_k) omega_k)`, `beta_k = u_k prod_{l<k} (1 - u_l)`, with `omega` fixed at
//! bnpy's `make_initomega` and `rho` a point estimate maximising the ELBO's sticks terms
//! (`OptimizerRhoOmegaBetter.negL_rho`, bnpy's `_find_optimum_rhoomega` with
//! `do_grad_omega = 0`).
//!
//! bnpy maximises with L-BFGS-B in `c = logit(rho)`, stopping at a relative change of the
//! objective of `1e4 * eps`. Here Newton's method on the same objective in the same
//! parametrisation (analytic gradient, Hessian by central differences of it, backtracking line
//! search) runs from bnpy's starting point until the gradient vanishes, so the answer is the
//! optimum itself, which the reference script checks bnpy's answer against.

use ndarray::{Array1, Array2};

use crate::special::{c_beta, digamma, ln_gamma, trigamma};

/// bnpy's `StickBreakUtil.EPS`: rho is kept in `[EPS, 1 - EPS]`.
pub const EPS: f64 = 1e-8;

/// `[K, K-1, ..., 1]` (bnpy's `kvec`).
pub fn kvec(k: usize) -> Vec<f64> {
    (0..k).map(|i| (k - i) as f64).collect()
}

/// `E[beta]` of the active topics and the leftover mass `prod_k (1 - rho_k)` (bnpy's
/// `rho2beta`, K + 1 entries split as (active, rem)).
pub fn rho_to_beta(rho: &[f64]) -> (Vec<f64>, f64) {
    let mut beta = Vec::with_capacity(rho.len());
    let mut rest = 1.0;
    for &r in rho {
        beta.push(r * rest);
        rest *= 1.0 - r;
    }
    (beta, rest)
}

/// bnpy's `beta2rho` for K active weights: `rho_k = beta_k / (1 - sum_{l<k} beta_l)`.
pub fn beta_to_rho(beta: &[f64]) -> Vec<f64> {
    let mut rho = Vec::with_capacity(beta.len());
    let mut cum = 0.0_f64;
    for &b in beta {
        rho.push(b / (1.0 - cum).max(1e-100));
        cum += b;
    }
    rho.into_iter().map(|r| r.clamp(EPS, 1.0 - EPS)).collect()
}

/// bnpy's `make_initrho(K, nDoc, gamma)`.
pub fn make_initrho(k: usize, n_doc: f64, gamma: f64) -> Vec<f64> {
    kvec(k)
        .into_iter()
        .map(|kv| {
            let eta1 = n_doc + 1.0;
            let eta0 = n_doc * kv + gamma;
            eta1 / (eta1 + eta0)
        })
        .collect()
}

/// bnpy's `make_initomega(K, nDoc, gamma)`: the omega every global step uses.
pub fn make_initomega(k: usize, n_doc: f64, gamma: f64) -> Vec<f64> {
    kvec(k)
        .into_iter()
        .map(|kv| (n_doc + 1.0) + (n_doc * kv + gamma))
        .collect()
}

/// What the sticks objective reads of the whole-data summary.
#[derive(Clone, Copy, Debug)]
pub struct SticksInput<'a> {
    /// `sum_d E[log pi_dk]`, length K.
    pub sum_log_pi: &'a [f64],
    /// bnpy's `sumLogPiRemVec`: `sum_d E[log pi_d,rem]`, tracked at the last position.
    pub sum_log_pi_rem_vec: &'a [f64],
    /// Number of groups (documents).
    pub n_doc: f64,
    /// Top-level concentration gamma.
    pub gamma: f64,
    /// Group concentration alpha.
    pub alpha: f64,
}

/// `negL_rho`: minus the ELBO terms that depend on rho (omega fixed) and its gradient in rho.
pub fn neg_l_rho(rho: &[f64], omega: &[f64], inp: &SticksInput) -> (f64, Vec<f64>) {
    let k = rho.len();
    let kv = kvec(k);
    let mut l = 0.0;
    let mut grad = vec![0.0; k];
    let mut ebeta = vec![0.0; k];
    let mut ebeta_gt = vec![0.0; k];
    let mut gtm1 = 1.0;
    for i in 0..k {
        ebeta[i] = rho[i] * gtm1;
        ebeta_gt[i] = (1.0 - rho[i]) * gtm1;
        gtm1 *= 1.0 - rho[i];
    }
    for i in 0..k {
        let (eta1, eta0) = (rho[i] * omega[i], (1.0 - rho[i]) * omega[i]);
        let dig_omega = digamma(omega[i]);
        let elogu = digamma(eta1) - dig_omega;
        let elog1mu = digamma(eta0) - dig_omega;
        let (on, off) = if inp.n_doc > 0.0 {
            (inp.n_doc + 1.0 - eta1, inp.n_doc * kv[i] + inp.gamma - eta0)
        } else {
            (1.0 - eta1, inp.gamma - eta0)
        };
        l += -c_beta(eta1, eta0) + on * elogu + off * elog1mu;
        grad[i] = omega[i] * (on * trigamma(eta1) - off * trigamma(eta0));
    }
    if inp.n_doc > 0.0 {
        let t: Vec<f64> = inp.sum_log_pi.iter().map(|v| inp.alpha * v).collect();
        let u: Vec<f64> = inp
            .sum_log_pi_rem_vec
            .iter()
            .map(|v| inp.alpha * v)
            .collect();
        l += (0..k)
            .map(|i| ebeta[i] * t[i] + ebeta_gt[i] * u[i])
            .sum::<f64>();
        // calc_Psi uses 1 - cumsum(Ebeta), calc_dEbeta_drho the products.
        let mut cum = 0.0;
        let gt_cum: Vec<f64> = ebeta
            .iter()
            .map(|b| {
                cum += b;
                1.0 - cum
            })
            .collect();
        for i in 0..k {
            let inv = 1.0 / (1.0 - rho[i]);
            let mut g = ebeta[i] / rho[i] * t[i] - gt_cum[i] * inv * u[i];
            for j in i + 1..k {
                g += -ebeta[j] * inv * t[j] - gt_cum[j] * inv * u[j];
            }
            grad[i] += g;
        }
    }
    (-l, grad.into_iter().map(|g| -g).collect())
}

fn sigmoid(c: f64) -> f64 {
    (1.0 / (1.0 + (-c).exp())).clamp(EPS, 1.0 - EPS)
}

fn f_and_grad_c(c: &[f64], omega: &[f64], inp: &SticksInput) -> (f64, Vec<f64>) {
    let rho: Vec<f64> = c.iter().map(|&v| sigmoid(v)).collect();
    let (f, g) = neg_l_rho(&rho, omega, inp);
    let gc = g.iter().zip(&rho).map(|(g, r)| g * r * (1.0 - r)).collect();
    (f, gc)
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting (None when singular).
fn solve(mut a: Array2<f64>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[[i, col]].abs().total_cmp(&a[[j, col]].abs()))?;
        if a[[piv, col]].abs() < 1e-300 {
            return None;
        }
        if piv != col {
            for j in 0..n {
                a.swap([piv, j], [col, j]);
            }
            b.swap(piv, col);
        }
        for i in col + 1..n {
            let f = a[[i, col]] / a[[col, col]];
            for j in col..n {
                a[[i, j]] -= f * a[[col, j]];
            }
            b[i] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|j| a[[i, j]] * x[j]).sum();
        x[i] = (b[i] - s) / a[[i, i]];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The optimum of [`neg_l_rho`] over rho (omega fixed), from `init` (bnpy's `initrho`: the
/// previous rho when K is unchanged, else [`make_initrho`]). Returns (rho, objective,
/// max |gradient in c|).
pub fn optimize_rho(init: &[f64], omega: &[f64], inp: &SticksInput) -> (Vec<f64>, f64, f64) {
    let k = init.len();
    let mut c: Vec<f64> = init
        .iter()
        .map(|&r| {
            let r = r.clamp(EPS, 1.0 - EPS);
            r.ln() - (-r).ln_1p()
        })
        .collect();
    let (mut f, mut g) = f_and_grad_c(&c, omega, inp);
    let f_init = f;
    let inf = |g: &[f64]| g.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for _ in 0..200 {
        if inf(&g) < 1e-12 {
            break;
        }
        let mut h = Array2::<f64>::zeros((k, k));
        for i in 0..k {
            let step = 1e-5 * c[i].abs().max(1.0);
            let mut cp = c.clone();
            let mut cm = c.clone();
            cp[i] += step;
            cm[i] -= step;
            let (_, gp) = f_and_grad_c(&cp, omega, inp);
            let (_, gm) = f_and_grad_c(&cm, omega, inp);
            for r in 0..k {
                h[[r, i]] = (gp[r] - gm[r]) / (2.0 * step);
            }
        }
        let hs = Array2::from_shape_fn((k, k), |(i, j)| 0.5 * (h[[i, j]] + h[[j, i]]));
        let neg_g: Vec<f64> = g.iter().map(|v| -v).collect();
        let mut dir = solve(hs, neg_g.clone()).unwrap_or_else(|| neg_g.clone());
        if dir.iter().zip(&g).map(|(d, g)| d * g).sum::<f64>() >= 0.0 {
            dir = neg_g;
        }
        let mut t = 1.0;
        let mut accepted = None;
        while t > 1e-12 {
            let cand: Vec<f64> = c.iter().zip(&dir).map(|(c, d)| c + t * d).collect();
            let (f2, g2) = f_and_grad_c(&cand, omega, inp);
            // Near the optimum f changes below its rounding: a smaller gradient decides.
            let flat = (f2 - f).abs() <= 1e-14 * f.abs().max(1.0);
            if f2.is_finite() && (f2 < f || (flat && inf(&g2) < inf(&g))) {
                accepted = Some((cand, f2, g2));
                break;
            }
            t *= 0.5;
        }
        match accepted {
            Some((cand, f2, g2)) => {
                c = cand;
                f = f2;
                g = g2;
            }
            None => break,
        }
    }
    let rho: Vec<f64> = c.iter().map(|&v| sigmoid(v)).collect();
    if f <= f_init {
        (rho, f, inf(&g))
    } else {
        (init.to_vec(), f_init, f64::NAN)
    }
}

/// bnpy's `L_alloc` (the top-level terms of the ELBO, `nDoc` a scalar).
pub fn l_alloc(rho: &[f64], omega: &[f64], n_doc: f64, alpha: f64, gamma: f64) -> f64 {
    let k = rho.len();
    let kv = kvec(k);
    let mut c_q = 0.0;
    let mut logp = 0.0;
    let mut sum_elogu = 0.0;
    let mut kv_elog1mu = 0.0;
    for i in 0..k {
        let (eta1, eta0) = (rho[i] * omega[i], (1.0 - rho[i]) * omega[i]);
        let both = digamma(eta1 + eta0);
        let elogu = digamma(eta1) - both;
        let elog1mu = digamma(eta0) - both;
        c_q -= c_beta(eta1, eta0);
        logp += (1.0 - eta1) * elogu + (gamma - eta0) * elog1mu;
        sum_elogu += elogu;
        kv_elog1mu += kv[i] * elog1mu;
    }
    let c_p = k as f64 * c_beta(1.0, gamma);
    c_p + c_q + logp + n_doc * k as f64 * alpha.ln() + n_doc * sum_elogu + n_doc * kv_elog1mu
}

/// `(eta1, eta0) = (rho omega, (1 - rho) omega)`.
pub fn etas(rho: &[f64], omega: &[f64]) -> (Array1<f64>, Array1<f64>) {
    (
        rho.iter().zip(omega).map(|(r, o)| r * o).collect(),
        rho.iter().zip(omega).map(|(r, o)| (1.0 - r) * o).collect(),
    )
}

/// `lnG` re-exported for the summary's cumulant terms.
pub(crate) fn gammaln(x: f64) -> f64 {
    ln_gamma(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input<'a>(a: &'a [f64], r: &'a [f64], n_doc: f64) -> SticksInput<'a> {
        SticksInput {
            sum_log_pi: a,
            sum_log_pi_rem_vec: r,
            n_doc,
            gamma: 5.0,
            alpha: 0.5,
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let a = [-2.0, -4.0, -6.0];
        let r = [0.0, 0.0, -20.0];
        let inp = input(&a, &r, 10.0);
        let omega = make_initomega(3, 10.0, 5.0);
        let rho = [0.3, 0.45, 0.2];
        let (_, g) = neg_l_rho(&rho, &omega, &inp);
        for i in 0..3 {
            let e = 1e-6;
            let mut p = rho;
            let mut m = rho;
            p[i] += e;
            m[i] -= e;
            let fd = (neg_l_rho(&p, &omega, &inp).0 - neg_l_rho(&m, &omega, &inp).0) / (2.0 * e);
            assert!(
                (fd - g[i]).abs() < 1e-6 * fd.abs().max(1.0),
                "{i}: {fd} vs {}",
                g[i]
            );
        }
    }

    #[test]
    fn without_documents_the_optimum_is_the_prior() {
        // bnpy's doctest: nDoc = 0 recovers q(u) = Beta(1, gamma), i.e. rho = 1 / (1 + gamma).
        let z = [0.0; 3];
        let inp = input(&z, &z, 0.0);
        let omega = vec![6.0; 3];
        let (rho, _, g) = optimize_rho(&[0.5, 0.5, 0.5], &omega, &inp);
        assert!(g < 1e-10);
        for r in rho {
            assert!((r - 1.0 / 6.0).abs() < 1e-10, "{r}");
        }
    }
}
