//! Variational Bayes steps of the DP mixture, in the order Algorithm 1 runs them:
//! local step (responsibilities), summary (sufficient statistics), global step (posteriors of the
//! components and the sticks), and the ELBO split as bnpy reports it,
//! `ELBO = L_data + L_alloc + L_entropy` (paper Eq. (elbo), Appendix B.2).

use ndarray::{Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

use crate::config::ObsKind;
use crate::dp::Sticks;
use crate::error::{Error, Result};
use crate::obs::{ObsPosterior, Prior};
use crate::summary::Summary;

/// The ELBO and its three terms.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ElboTerms {
    /// `E[log p(x | z, theta)] + E[log p(theta)] - E[log q(theta)]`.
    pub data: f64,
    /// `E[log p(z | u)] + E[log p(u)] - E[log q(u)]`.
    pub alloc: f64,
    /// `-E[log q(z)] = -sum r ln r`.
    pub entropy: f64,
    /// The sum of the three.
    pub total: f64,
    /// `total / (N D)` (bnpy reports its loss as minus this).
    pub normalized: f64,
}

/// A fitted DP mixture: prior, component posteriors and sticks.
#[derive(Clone, Debug, PartialEq)]
pub struct DpmmModel {
    /// Prior of the components.
    pub prior: Prior,
    /// Stick-breaking gamma1.
    pub gamma1: f64,
    /// Stick-breaking gamma0.
    pub gamma0: f64,
    /// Component posteriors.
    pub obs: ObsPosterior,
    /// Stick posteriors.
    pub sticks: Sticks,
}

/// Checks that `x` is a non-empty N x D batch of finite numbers.
pub fn check_batch(x: ArrayView2<f64>, d: usize, what: &str) -> Result<()> {
    if x.nrows() == 0 {
        return Err(Error::input(format!("{what}: empty batch (0 points)")));
    }
    if x.ncols() != d {
        return Err(Error::input(format!(
            "{what}: wrong dimension, points have {} columns but the model has D = {d}",
            x.ncols()
        )));
    }
    if let Some(pos) = x.iter().position(|v| !v.is_finite()) {
        let (r, c) = (pos / d.max(1), pos % d.max(1));
        return Err(Error::input(format!(
            "{what}: non-finite value {} at point {r}, dimension {c}",
            x[[r, c]]
        )));
    }
    Ok(())
}

/// Smallest responsibility kept: bnpy floors every normalised responsibility at 1e-40.
pub const RESP_FLOOR: f64 = 1e-40;
/// `exp(-100) / s < 1e-40` for any row sum `s >= 1`: such entries end at the floor.
const SKIP_BELOW: f64 = -100.0;

/// Row-wise softmax in place (log-sum-exp with the row maximum subtracted, then floored at
/// [`RESP_FLOOR`], as bnpy does).
pub fn softmax_rows(logp: &mut Array2<f64>) {
    for mut row in logp.outer_iter_mut() {
        let mx = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut s = 0.0;
        for v in row.iter_mut() {
            *v = (*v - mx).exp();
            s += *v;
        }
        let inv = 1.0 / s;
        row.mapv_inplace(|v| (v * inv).max(RESP_FLOOR));
    }
}

impl DpmmModel {
    /// Global step: posteriors of every component and of the sticks from the statistics.
    pub fn global_step(prior: &Prior, gamma1: f64, gamma0: f64, ss: &Summary) -> Result<Self> {
        if ss.d() != prior.d {
            return Err(Error::input(format!(
                "summary has D = {} but the prior D = {}",
                ss.d(),
                prior.d
            )));
        }
        let obs = ObsPosterior::from_summary(prior, ss)?;
        let sticks = Sticks::from_counts(&ss.n, gamma1, gamma0);
        Ok(Self {
            prior: prior.clone(),
            gamma1,
            gamma0,
            obs,
            sticks,
        })
    }

    /// Number of components K.
    pub fn k(&self) -> usize {
        self.obs.k()
    }

    /// Dimension D.
    pub fn d(&self) -> usize {
        self.prior.d
    }

    /// Observation model kind.
    pub fn kind(&self) -> ObsKind {
        self.prior.kind
    }

    /// Unnormalised log responsibilities `E[log beta_k] + E[log p(x_n | theta_k)]`, N x K.
    pub fn log_resp_unnorm(&self, x: ArrayView2<f64>) -> Result<Array2<f64>> {
        check_batch(x, self.d(), "local step")?;
        let mut l = self.obs.log_lik(x);
        l += &self.sticks.elogbeta.view().insert_axis(Axis(0));
        Ok(l)
    }

    /// Local step: responsibilities `r_nk ∝ exp(E[log beta_k] + E[log p(x_n | theta_k)])`.
    pub fn local_step(&self, x: ArrayView2<f64>) -> Result<Array2<f64>> {
        if self.kind() == ObsKind::Diag {
            check_batch(x, self.d(), "local step")?;
            return Ok(self.local_step_diag(x));
        }
        let mut l = self.log_resp_unnorm(x)?;
        softmax_rows(&mut l);
        Ok(l)
    }

    /// The diagonal local step fused into one pass per point (log-likelihood, max, exp,
    /// normalise). Entries more than [`SKIP_BELOW`] under the row maximum are floored without an
    /// `exp`: their normalised value is below [`RESP_FLOOR`], so the result is unchanged.
    fn local_step_diag(&self, x: ArrayView2<f64>) -> Array2<f64> {
        let (n, d) = x.dim();
        let k = self.k();
        let xs = x.as_standard_layout();
        let m = self.obs.m.as_standard_layout();
        let p = self.obs.factor.as_standard_layout();
        let (Some(xs), Some(m), Some(p)) = (xs.as_slice(), m.as_slice(), p.as_slice()) else {
            // Standard layout is always contiguous; keep the generic path as a fallback.
            let mut l = self.obs.log_lik(x);
            l += &self.sticks.elogbeta.view().insert_axis(Axis(0));
            softmax_rows(&mut l);
            return l;
        };
        let df = d as f64;
        let base: Vec<f64> = (0..k)
            .map(|j| {
                -0.5 * df * crate::special::LN_2PI + 0.5 * self.obs.e_logdet[j]
                    - 0.5 * df / self.obs.kappa[j]
                    + self.sticks.elogbeta[j]
            })
            .collect();
        let mut out = vec![0.0; n * k];
        // Blocks of points, transposed, so the distance loop runs over points (vectorisable);
        // per point and component the arithmetic is the same as the plain loop.
        const BLOCK: usize = 128;
        let mut xt = vec![0.0; d * BLOCK];
        let mut dist = vec![0.0; BLOCK];
        let mut lb = vec![0.0; k * BLOCK];
        for start in (0..n).step_by(BLOCK) {
            let bl = BLOCK.min(n - start);
            for i in 0..bl {
                for a in 0..d {
                    xt[a * BLOCK + i] = xs[(start + i) * d + a];
                }
            }
            for j in 0..k {
                let (mj, pj) = (&m[j * d..(j + 1) * d], &p[j * d..(j + 1) * d]);
                let dist = &mut dist[..bl];
                dist.fill(0.0);
                for a in 0..d {
                    let (ma, pa) = (mj[a], pj[a]);
                    for (acc, &xv) in dist.iter_mut().zip(&xt[a * BLOCK..a * BLOCK + bl]) {
                        let t = xv - ma;
                        *acc += pa * t * t;
                    }
                }
                for (l, &dd) in lb[j * BLOCK..j * BLOCK + bl].iter_mut().zip(dist.iter()) {
                    *l = base[j] - 0.5 * dd;
                }
            }
            for i in 0..bl {
                let o = &mut out[(start + i) * k..(start + i + 1) * k];
                let mut mx = f64::NEG_INFINITY;
                for (j, oj) in o.iter_mut().enumerate() {
                    let v = lb[j * BLOCK + i];
                    *oj = v;
                    mx = mx.max(v);
                }
                let mut s = 0.0;
                for v in o.iter_mut() {
                    let t = *v - mx;
                    *v = if t < SKIP_BELOW { 0.0 } else { t.exp() };
                    s += *v;
                }
                let inv = 1.0 / s;
                for v in o.iter_mut() {
                    *v = (*v * inv).max(RESP_FLOOR);
                }
            }
        }
        Array2::from_shape_vec((n, k), out).unwrap_or_else(|_| Array2::zeros((n, k)))
    }

    /// Summary step for a batch under this model: local step, then statistics.
    pub fn summarize(&self, x: ArrayView2<f64>) -> Result<(Array2<f64>, Summary)> {
        let resp = self.local_step(x)?;
        let ss = Summary::from_resp(self.kind(), x, resp.view())?;
        Ok((resp, ss))
    }

    /// The ELBO of the statistics `ss` under this model (right after the global step on `ss`).
    pub fn elbo(&self, ss: &Summary) -> Result<ElboTerms> {
        let data = self.obs.elbo_data(&self.prior, ss)?;
        let alloc = self.sticks.l_alloc(self.gamma1, self.gamma0);
        let entropy = ss.entropy.sum();
        let total = data + alloc + entropy;
        if !total.is_finite() {
            return Err(Error::Numerical(format!(
                "non-finite ELBO (data {data}, alloc {alloc}, entropy {entropy})"
            )));
        }
        let scale = ss.total() * self.d() as f64;
        Ok(ElboTerms {
            data,
            alloc,
            entropy,
            total,
            normalized: total / scale,
        })
    }
}

/// One iteration of full-batch VB as recorded in a fit report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterRecord {
    /// Iteration (or lap) index.
    pub iter: usize,
    /// Number of components.
    pub k: usize,
    /// Counts N_k.
    pub n_k: Vec<f64>,
    /// ELBO terms after this iteration's global step.
    pub elbo: ElboTerms,
    /// Moves accepted in this lap (memoVB only), e.g. "birth +3", "merge 2<-5".
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub moves: Vec<String>,
}

/// `iters` iterations of full-batch VB from given initial responsibilities: summary, global step,
/// ELBO, local step. Returns the final model, the final responsibilities and the history.
pub fn full_batch_vb(
    x: ArrayView2<f64>,
    init_resp: ArrayView2<f64>,
    prior: &Prior,
    gamma1: f64,
    gamma0: f64,
    iters: usize,
) -> Result<(DpmmModel, Array2<f64>, Vec<IterRecord>)> {
    check_batch(x, prior.d, "full-batch VB")?;
    check_resp(init_resp, x.nrows())?;
    let mut resp = init_resp.to_owned();
    let mut history = Vec::with_capacity(iters);
    let mut model = None;
    for it in 0..iters.max(1) {
        let ss = Summary::from_resp(prior.kind, x, resp.view())?;
        let m = DpmmModel::global_step(prior, gamma1, gamma0, &ss)?;
        let elbo = m.elbo(&ss)?;
        history.push(IterRecord {
            iter: it,
            k: m.k(),
            n_k: ss.n.to_vec(),
            elbo,
            moves: Vec::new(),
        });
        resp = m.local_step(x)?;
        model = Some(m);
    }
    let model = model.ok_or_else(|| Error::input("full-batch VB needs at least one iteration"))?;
    Ok((model, resp, history))
}

/// Checks that initial responsibilities are N x K, finite, non-negative with rows summing to 1.
pub fn check_resp(resp: ArrayView2<f64>, n: usize) -> Result<()> {
    if resp.nrows() != n {
        return Err(Error::input(format!(
            "initial responsibilities have {} rows but there are {n} points",
            resp.nrows()
        )));
    }
    if resp.ncols() == 0 {
        return Err(Error::input("initial responsibilities have 0 columns"));
    }
    for (i, row) in resp.outer_iter().enumerate() {
        if row.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(Error::input(format!(
                "initial responsibilities: row {i} has a negative or non-finite entry"
            )));
        }
        let s: f64 = row.sum();
        if (s - 1.0).abs() > 1e-6 {
            return Err(Error::input(format!(
                "initial responsibilities: row {i} sums to {s}, not 1"
            )));
        }
    }
    Ok(())
}
