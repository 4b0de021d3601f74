//! TS-Stellar's skill level: bnpy's `HDPTopicModel` (Hughes, Kim & Sudderth 2015; bnpy commit
//! ffc2242) with Gaussian topics, fitted by memoized VB (paper Eq. hdp2 and hdptask).
//!
//! # The model
//!
//! Groups `j` (tasks) are documents, skill latents `z_jn` their tokens, skills Gaussian topics
//! `theta_k` (DiagGauss: Normal-Gamma per dimension; Gauss: Normal-Wishart) shared through
//! top-level sticks, every group with its own weights:
//!
//! ```text
//! u_k ~ Beta(1, gamma),  beta_k = u_k prod_{l<k} (1 - u_l)        (G ~ DP(gamma, G_0))
//! pi_j ~ Dir(alpha beta_1, ..., alpha beta_K, alpha beta_rem)      (G_j ~ DP(alpha, G))
//! c_jn ~ Cat(pi_j),  z_jn ~ N(mu_{c_jn}, Sigma_{c_jn})
//! ```
//!
//! (the paper's Eq. hdp2 writes the two concentrations the other way round; here `gamma` is
//! the top level, the knowledge config's `gamma0`, and `alpha` the group level, `alpha`, as in
//! bnpy).
//!
//! # What bnpy does and what this does
//!
//! bnpy's variational posterior is `q(c_jn) = Cat(r_jn)`, `q(pi_j) = Dir(theta_j)`,
//! `q(u_k) = Beta(rho_k omega_k, (1 - rho_k) omega_k)` and the topics' conjugate posteriors,
//! truncated to K active topics. This module follows bnpy's source step by step:
//!
//! - local step ([`local`]; `LocalStepSingleDoc`): per group, from `P = alpha E[beta]`,
//!   `N_jk = P_k sum_n L_nk / sum_l L_nl P_l`, `P_k = exp psi(N_jk + alpha E[beta_k])`,
//!   until the counts move less than 1e-3 (checked every 5th iteration, at most 100), then
//!   `r_nk prop. L_nk P_k`, `theta_jk = N_jk + alpha E[beta_k]`, `theta_j,rem = alpha E[beta_rem]`;
//! - summary ([`summary`]; `calcSummaryStats`): the topics' statistics, `sum_j E[log pi_jk]`
//!   and the ELBO's local terms, additive over groups;
//! - global step ([`memo::HdpMemo::global_step`]; `update_global_params_VB`): the topics'
//!   posteriors; `omega_k = (nDoc + 1) + nDoc (K - k) + gamma` (`make_initomega`, fixed) and
//!   `rho` the maximiser of the sticks' ELBO terms (`OptimizerRhoOmegaBetter.negL_rho`), a
//!   point estimate: bnpy runs L-BFGS-B; [`sticks`] runs Newton's method on the same
//!   objective to its optimum;
//! - ELBO ([`memo::elbo_of`]; `calcELBO`): `L_alloc + L_slack + L_cDtheta + L_entropy + L_data`;
//! - memoVB ([`memo`]; `MemoVBMovesAlg`): one batch per group, `SS - SS_old[b] + SS_new[b]`,
//!   a global step after every batch, merges planned at a lap's start and judged at its end.
//!
//! bnpy's birth move fails on grouped data at commit ffc2242; new topics come instead from a
//! DP mixture fitted to an arriving group's latents (see [`memo`]), and merges fold duplicates
//! back. `tests/bnpy_hdp_reference.rs` checks the laps and a merge round against values bnpy
//! computed (`scripts/python/bnpy_hdp_reference.py`).
//!
//! # A group's skill mixture without its task index
//!
//! At evaluation the policy does not know which task it is in. A group's mixture is inferred
//! from the skill latents it has seen (the current episode's observations encoded by the
//! skill-level VAE, `z_n ~ q_phi(z | o_n)`) by the same local step with the learned global
//! parameters held fixed ([`HdpModel::infer_group`]):
//!
//! ```text
//! q(pi_*) = Dir(theta_*),  theta_*k = alpha E[beta_k] + sum_n r_nk,
//! r_nk prop. exp(E[log pi_*k] + E[log N(z_n | mu_k, Sigma_k)])
//! ```
//!
//! and the skill prior is the mixture `sum_k E[pi_*k] N(mu_k, Sigma_k)`, aggregated as the
//! paper's Eq. hdptask does for the task Gaussian. With no latents yet it is the top-level
//! mixture `E[beta]` (the prior of a group the model has not seen).

pub mod local;
pub mod memo;
pub mod sticks;
pub mod summary;

use ndarray::{Array1, Array2, ArrayView2, Axis, concatenate};

use crate::config::{KnowledgeConfig, ModelKind, ObsKind};
use crate::dp::Sticks;
use crate::error::{Error, Result};
use crate::obs::{ObsPosterior, Prior};
use crate::report::{FitReport, HdpReport, REPORT_FORMAT, SticksReport};
use crate::snapshot::{KnowledgeSnapshot, SNAPSHOT_FORMAT};
use crate::vb::IterRecord;

pub use local::GroupLocal;
pub use memo::{HdpElbo, HdpMemo};

/// A fitted HDP topic model: what the policy and reports read of an [`HdpMemo`].
#[derive(Clone, Debug)]
pub struct HdpModel {
    /// Topic prior.
    pub prior: Prior,
    /// Topic posteriors.
    pub obs: ObsPosterior,
    /// Top-level sticks `q(u_k) = Beta(eta1_k, eta0_k)`, `eta1 = rho omega`,
    /// `eta0 = (1 - rho) omega`.
    pub sticks: Sticks,
    /// `rho` (point estimate), length K.
    pub rho: Array1<f64>,
    /// `omega`, length K.
    pub omega: Array1<f64>,
    /// E[beta_k], length K; the leftover `1 - sum` is the mass of unseen topics.
    pub beta: Array1<f64>,
    /// Group concentration alpha.
    pub alpha: f64,
    /// q(pi_j) = Dir(theta_j, theta_j,rem): groups x K.
    pub theta: Array2<f64>,
    /// theta_j,rem of every group.
    pub theta_rem: Array1<f64>,
    /// Responsibilities of the points, N x K, groups stacked in order.
    pub resp: Array2<f64>,
    /// Counts N_k.
    pub counts: Array1<f64>,
    /// Stable topic ids (across merges and prunes), length K.
    pub uids: Vec<u64>,
    /// Per-lap history.
    pub history: Vec<IterRecord>,
}

impl HdpModel {
    /// The model an engine holds (None before data).
    pub fn from_memo(memo: &HdpMemo) -> Result<Option<Self>> {
        let (Some(t), Some(g)) = (memo.total(), memo.global()) else {
            return Ok(None);
        };
        let (beta, _) = g.beta();
        let (eta1, eta0) = sticks::etas(&g.rho, &g.omega);
        let k = t.k();
        let ng = memo.batches().len();
        let mut theta = Array2::zeros((ng, k));
        let mut theta_rem = Array1::zeros(ng);
        for (j, b) in memo.batches().iter().enumerate() {
            theta.row_mut(j).assign(&b.local.theta);
            theta_rem[j] = b.local.theta_rem;
        }
        let views: Vec<_> = memo.batches().iter().map(|b| b.local.resp.view()).collect();
        let resp = concatenate(Axis(0), &views)
            .map_err(|e| Error::input(format!("hdp responsibilities: {e}")))?;
        Ok(Some(Self {
            prior: memo.prior().clone(),
            obs: g.obs.clone(),
            sticks: Sticks::from_eta(eta1, eta0),
            rho: Array1::from(g.rho.clone()),
            omega: Array1::from(g.omega.clone()),
            beta: Array1::from(beta),
            alpha: memo.config().alpha,
            theta,
            theta_rem,
            resp,
            counts: t.obs.n.clone(),
            uids: memo.uids().to_vec(),
            history: memo.history().to_vec(),
        }))
    }

    /// Number of topics.
    pub fn k(&self) -> usize {
        self.beta.len()
    }

    /// Leftover top-level mass `1 - sum_k E[beta_k]`.
    pub fn beta_rem(&self) -> f64 {
        (1.0 - self.beta.sum()).max(1e-300)
    }

    /// E[pi_jk] = theta_jk / (sum_k theta_jk + theta_j,rem) of every group, groups x K (rows
    /// sum to just under 1).
    pub fn group_weights(&self) -> Array2<f64> {
        let mut w = self.theta.clone();
        for (j, mut row) in w.outer_iter_mut().enumerate() {
            let s = row.sum() + self.theta_rem[j];
            row.mapv_inplace(|v| v / s);
        }
        w
    }

    /// The local step of a new group from its skill latents `z` (n x D) with the learned
    /// global parameters held fixed: its `q(pi) = Dir(theta)` and responsibilities (see the
    /// module docs). Nothing in the model changes.
    pub fn infer_group(&self, z: ArrayView2<f64>) -> Result<GroupLocal> {
        crate::vb::check_batch(z, self.obs.d, "skill latents")?;
        let ab: Vec<f64> = self.beta.iter().map(|b| self.alpha * b).collect();
        Ok(local::local_step(
            self.obs.log_lik(z).view(),
            &ab,
            self.alpha * self.beta_rem(),
            memo::LOCAL_ITERS,
            memo::LOCAL_THR,
        ))
    }

    /// The skill mixture inferred from skill latents `z` (see [`Self::infer_group`]) as a
    /// snapshot the policy can read, weights `E[pi_k]`; the top-level mixture when `z` has no
    /// rows.
    pub fn inferred_snapshot(&self, z: ArrayView2<f64>, version: u64) -> Result<KnowledgeSnapshot> {
        if z.nrows() == 0 {
            return self.top_snapshot(version);
        }
        let lp = self.infer_group(z)?;
        self.snapshot_with(lp.expected_pi().to_vec(), version)
    }

    /// The task-level Gaussian of every group (paper Eq. hdptask), from the group weights
    /// renormalised over the K topics: (means, standard deviations), both groups x D.
    pub fn task_gaussians(&self) -> (Array2<f64>, Array2<f64>) {
        let w = self.group_weights();
        let var = self.obs.expected_variances();
        let (g, d) = (w.nrows(), self.obs.d);
        let mut mu = Array2::zeros((g, d));
        let mut sd = Array2::zeros((g, d));
        for j in 0..g {
            let s: f64 = w.row(j).sum();
            for a in 0..d {
                let m: f64 = (0..self.k())
                    .map(|i| w[[j, i]] / s * self.obs.m[[i, a]])
                    .sum();
                let v: f64 = (0..self.k())
                    .map(|i| w[[j, i]] / s * (var[[i, a]] + (self.obs.m[[i, a]] - m).powi(2)))
                    .sum();
                mu[[j, a]] = m;
                sd[[j, a]] = v.sqrt();
            }
        }
        (mu, sd)
    }

    /// The skill mixture of group `j` as a snapshot the policy can read: every topic with its
    /// mean and expected variance, weighted by the group's `E[pi_jk]` (TS-Stellar's skill prior
    /// for task `j`). Topics keep their indices, so component `k` is the same skill in every
    /// group's snapshot. `version` is stored as given.
    pub fn group_snapshot(&self, j: usize, version: u64) -> Result<KnowledgeSnapshot> {
        if j >= self.theta.nrows() {
            return Err(Error::input(format!(
                "hdp: group {j} out of range (the model has {} groups)",
                self.theta.nrows()
            )));
        }
        let w = self.group_weights();
        self.snapshot_with(w.row(j).to_vec(), version)
    }

    /// The top-level skill mixture (weights `E[beta_k]`): the skill prior of a group the model
    /// has not seen.
    pub fn top_snapshot(&self, version: u64) -> Result<KnowledgeSnapshot> {
        self.snapshot_with(self.beta.to_vec(), version)
    }

    fn snapshot_with(&self, weights: Vec<f64>, version: u64) -> Result<KnowledgeSnapshot> {
        let rows = |a: &Array2<f64>| a.outer_iter().map(|r| r.to_vec()).collect::<Vec<_>>();
        let snapshot = KnowledgeSnapshot {
            format: SNAPSHOT_FORMAT,
            version,
            model: ModelKind::Hdp,
            obs: self.prior.kind,
            k: self.k(),
            d: self.obs.d,
            counts: self.counts.to_vec(),
            means: rows(&self.obs.m),
            variances: rows(&self.obs.expected_variances()),
            covariances: match self.prior.kind {
                ObsKind::Full => Some(rows(&self.obs.expected_covariances())),
                ObsKind::Diag => None,
            },
            weights,
            elbo: self.history.last().map(|h| h.elbo),
            ids: self.uids.clone(),
            slots: Vec::new(),
        };
        snapshot.validate()?;
        Ok(snapshot)
    }
}

/// Fits the HDP to latents `x` (N x D) with a group id per latent: every group arrives at
/// once (each proposing its topics, in group order), then memoVB laps with merges.
pub fn fit_hdp(cfg: &KnowledgeConfig, x: ArrayView2<f64>, groups: &[usize]) -> Result<HdpModel> {
    let cfg = KnowledgeConfig {
        model: ModelKind::Hdp,
        ..cfg.clone()
    };
    cfg.validate()?;
    crate::vb::check_batch(x, x.ncols(), "hdp")?;
    if groups.len() != x.nrows() {
        return Err(Error::input(format!(
            "{} group ids for {} latents",
            groups.len(),
            x.nrows()
        )));
    }
    let ng = groups.iter().copied().max().map_or(0, |m| m + 1);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); ng];
    for (i, &g) in groups.iter().enumerate() {
        members[g].push(i);
    }
    if let Some(j) = members.iter().position(Vec::is_empty) {
        return Err(Error::input(format!(
            "group {j} has no latents (empty batch)"
        )));
    }
    let mut memo = HdpMemo::new(cfg, x.ncols())?;
    memo.set_groups(
        members
            .iter()
            .enumerate()
            .map(|(j, m)| (j, x.select(Axis(0), m)))
            .collect(),
    )?;
    let mut model = HdpModel::from_memo(&memo)?.ok_or_else(|| Error::input("no data"))?;
    // Rows back in the caller's order.
    let order: Vec<usize> = members.iter().flatten().copied().collect();
    let mut resp = Array2::zeros(model.resp.dim());
    for (stacked, &orig) in order.iter().enumerate() {
        resp.row_mut(orig).assign(&model.resp.row(stacked));
    }
    model.resp = resp;
    Ok(model)
}

/// Fits the HDP and packs the result as a [`FitReport`].
pub fn fit_hdp_report(
    cfg: &KnowledgeConfig,
    x: ArrayView2<f64>,
    groups: &[usize],
    labels: &[String],
) -> Result<FitReport> {
    let m = fit_hdp(cfg, x, groups)?;
    let rows = |a: &Array2<f64>| a.outer_iter().map(|r| r.to_vec()).collect::<Vec<_>>();
    let (tm, ts) = m.task_gaussians();
    let elbo = m
        .history
        .last()
        .map(|h| h.elbo)
        .ok_or_else(|| Error::input("no iterations"))?;
    Ok(FitReport {
        format: REPORT_FORMAT,
        model: ModelKind::Hdp,
        obs: cfg.obs,
        config: cfg.clone(),
        n: x.nrows(),
        d: x.ncols(),
        k: m.k(),
        counts: m.counts.to_vec(),
        means: rows(&m.obs.m),
        variances: rows(&m.obs.expected_variances()),
        sticks: SticksReport {
            eta1: m.sticks.eta1.to_vec(),
            eta0: m.sticks.eta0.to_vec(),
            weights: m.beta.to_vec(),
        },
        elbo,
        history: m.history.clone(),
        hdp: Some(HdpReport {
            groups: labels.to_vec(),
            group_weights: rows(&m.group_weights()),
            task_means: rows(&tm),
            task_sigmas: rows(&ts),
        }),
    })
}
