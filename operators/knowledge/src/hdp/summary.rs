//! The HDP's sufficient statistics of a batch of groups (bnpy's `HDPTopicModel.calcSummaryStats`
//! with `doPrecompEntropy = 1, doTrackTruncationGrowth = 1`): the observation statistics, the
//! per-topic sums of `E[log pi_dk]`, and the ELBO's non-linear local terms, all additive over
//! batches so memoVB can keep one per batch and replace it (`SS - SS_old[b] + SS_new[b]`).

use ndarray::{Array1, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::config::ObsKind;
use crate::error::{Error, Result};
use crate::hdp::local::GroupLocal;
use crate::hdp::sticks::gammaln;
use crate::special::digamma;
use crate::summary::Summary;

/// Statistics of one batch of groups (or of all data, their sum).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HdpSummary {
    /// Observation statistics (`N_k`, sums, second moments) and `Hresp` as `entropy`.
    pub obs: Summary,
    /// Number of groups `nDoc`.
    pub n_doc: f64,
    /// `sumLogPi_k = sum_d E[log pi_dk]`.
    pub sum_log_pi: Array1<f64>,
    /// `sum_d E[log pi_d,rem]` (bnpy's `sumLogPiRemVec`, whose only non-zero entry is the
    /// last: kept as that entry).
    pub sum_log_pi_rem: f64,
    /// `slackTheta_k = sum_d (N_dk - theta_dk) E[log pi_dk]`.
    pub slack_theta: Array1<f64>,
    /// `slackThetaRem = -sum_d theta_rem E[log pi_d,rem]`.
    pub slack_theta_rem: f64,
    /// `gammalnTheta_k = sum_d lnG(theta_dk)`.
    pub gammaln_theta: Array1<f64>,
    /// `sum_d lnG(sum_k theta_dk + theta_rem)`.
    pub gammaln_sum_theta: f64,
    /// `sum_d lnG(theta_rem)`.
    pub gammaln_theta_rem: f64,
}

/// The non-additive fields of a pair `(a, b)` merged (bnpy's merge terms).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergeTerms {
    /// `-sum_n (r_na + r_nb) ln(r_na + r_nb)`.
    pub hresp: f64,
    /// `sum_d E[log pi_d,ab]`.
    pub sum_log_pi: f64,
    /// `sum_d lnG(theta_da + theta_db)`.
    pub gammaln_theta: f64,
    /// `-sum_d (alpha E[beta_a] + alpha E[beta_b]) E[log pi_d,ab]`.
    pub slack_theta: f64,
}

impl MergeTerms {
    /// Zero terms (the identity of [`MergeTerms::plus`]).
    pub fn zero() -> Self {
        Self {
            hresp: 0.0,
            sum_log_pi: 0.0,
            gammaln_theta: 0.0,
            slack_theta: 0.0,
        }
    }

    /// Sum over batches.
    pub fn plus(self, o: Self) -> Self {
        Self {
            hresp: self.hresp + o.hresp,
            sum_log_pi: self.sum_log_pi + o.sum_log_pi,
            gammaln_theta: self.gammaln_theta + o.gammaln_theta,
            slack_theta: self.slack_theta + o.slack_theta,
        }
    }

    /// The terms of merging `a` and `b` in one group's local parameters.
    pub fn of_group(lp: &GroupLocal, a: usize, b: usize) -> Self {
        let mut h = 0.0;
        for row in lp.resp.outer_iter() {
            let r = row[a] + row[b];
            if r > 0.0 {
                h -= r * r.ln();
            }
        }
        let theta = lp.theta[a] + lp.theta[b];
        let elog = digamma(theta) - lp.digamma_sum_theta();
        Self {
            hresp: h,
            sum_log_pi: elog,
            gammaln_theta: gammaln(theta),
            slack_theta: elog * -(lp.alpha_ebeta[a] + lp.alpha_ebeta[b]),
        }
    }
}

impl HdpSummary {
    /// Statistics of one group's points `x` (N_d x D) under its local parameters.
    pub fn of_group(kind: ObsKind, x: ArrayView2<f64>, lp: &GroupLocal) -> Result<Self> {
        let obs = Summary::from_resp(kind, x, lp.resp.view())?;
        let elog = lp.elog_pi();
        let elog_rem = lp.elog_pi_rem();
        let slack = (&lp.doc_topic_count - &lp.theta) * &elog;
        Ok(Self {
            obs,
            n_doc: 1.0,
            sum_log_pi: elog,
            sum_log_pi_rem: elog_rem,
            slack_theta: slack,
            slack_theta_rem: -(lp.theta_rem * elog_rem),
            gammaln_theta: lp.theta.mapv(gammaln),
            gammaln_sum_theta: gammaln(lp.theta.sum() + lp.theta_rem),
            gammaln_theta_rem: gammaln(lp.theta_rem),
        })
    }

    /// Number of topics K.
    pub fn k(&self) -> usize {
        self.obs.k()
    }

    fn check(&self, o: &Self) -> Result<()> {
        if self.k() != o.k() {
            return Err(Error::input(format!(
                "hdp summaries: K = {} vs {}",
                self.k(),
                o.k()
            )));
        }
        Ok(())
    }

    /// `self += o`.
    pub fn add_assign(&mut self, o: &Self) -> Result<()> {
        self.check(o)?;
        self.obs.add_assign(&o.obs)?;
        self.n_doc += o.n_doc;
        self.sum_log_pi += &o.sum_log_pi;
        self.sum_log_pi_rem += o.sum_log_pi_rem;
        self.slack_theta += &o.slack_theta;
        self.slack_theta_rem += o.slack_theta_rem;
        self.gammaln_theta += &o.gammaln_theta;
        self.gammaln_sum_theta += o.gammaln_sum_theta;
        self.gammaln_theta_rem += o.gammaln_theta_rem;
        Ok(())
    }

    /// `self -= o`.
    pub fn sub_assign(&mut self, o: &Self) -> Result<()> {
        self.check(o)?;
        self.obs.sub_assign(&o.obs)?;
        self.n_doc -= o.n_doc;
        self.sum_log_pi -= &o.sum_log_pi;
        self.sum_log_pi_rem -= o.sum_log_pi_rem;
        self.slack_theta -= &o.slack_theta;
        self.slack_theta_rem -= o.slack_theta_rem;
        self.gammaln_theta -= &o.gammaln_theta;
        self.gammaln_sum_theta -= o.gammaln_sum_theta;
        self.gammaln_theta_rem -= o.gammaln_theta_rem;
        Ok(())
    }

    /// `b` folded into `a` and removed (bnpy's `SuffStatBag.mergeComps`): additive fields
    /// add, the tracked fields take the merge terms `m`, the remainder stays last.
    pub fn merged(&self, a: usize, b: usize, m: &MergeTerms) -> Self {
        let keep: Vec<usize> = (0..self.k()).filter(|&k| k != b).collect();
        let mut obs = self.obs.merge(a, b, m.hresp);
        // Summary::merge put the entropy at a's row, which (a < b) keeps its index.
        let ia = if a < b { a } else { a - 1 };
        obs.entropy[ia] = m.hresp;
        let fold = |v: &Array1<f64>, val: f64| {
            let mut v = v.clone();
            v[a] = val;
            v.select(ndarray::Axis(0), &keep)
        };
        Self {
            obs,
            sum_log_pi: fold(&self.sum_log_pi, m.sum_log_pi),
            slack_theta: fold(&self.slack_theta, m.slack_theta),
            gammaln_theta: fold(&self.gammaln_theta, m.gammaln_theta),
            ..self.clone()
        }
    }

    /// Only topics `keep`, in that order.
    pub fn select(&self, keep: &[usize]) -> Self {
        let ax = ndarray::Axis(0);
        Self {
            obs: self.obs.select(keep),
            sum_log_pi: self.sum_log_pi.select(ax, keep),
            slack_theta: self.slack_theta.select(ax, keep),
            gammaln_theta: self.gammaln_theta.select(ax, keep),
            ..self.clone()
        }
    }

    /// `extra` empty topics appended (bnpy's `insertEmptyComps`).
    pub fn with_extra(&self, extra: usize) -> Self {
        let ext = |v: &Array1<f64>| {
            v.iter()
                .copied()
                .chain(std::iter::repeat_n(0.0, extra))
                .collect::<Array1<f64>>()
        };
        Self {
            obs: self.obs.with_extra(extra),
            sum_log_pi: ext(&self.sum_log_pi),
            slack_theta: ext(&self.slack_theta),
            gammaln_theta: ext(&self.gammaln_theta),
            ..self.clone()
        }
    }
}
