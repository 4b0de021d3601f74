//! [`KnowledgeConfig`]: the knowledge space's hyperparameters (paper Appendix B, bnpy's names).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which Dirichlet-process model the knowledge space is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// DP mixture (T-Stellar, bnpy `DPMixtureModel`).
    Dpmm,
    /// Hierarchical DP topic model (TS-Stellar, bnpy `HDPTopicModel`).
    Hdp,
}

/// Which Gaussian observation model each component carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObsKind {
    /// Diagonal covariance, Normal-Gamma per dimension (bnpy `DiagGauss`).
    Diag,
    /// Full covariance, Normal-Wishart (bnpy `Gauss`).
    Full,
}

/// Which batches the refinement sweeps of a birth or delete proposal (and of the current state
/// it is judged against) visit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RefineScope {
    /// Every batch (bnpy's full-data refinement; [`KnowledgeConfig::exact`]).
    All,
    /// Only batches holding a point of the component the move splits or removes
    /// (responsibility above [`crate::memo::TOUCH_RESP`]); the others keep their memoized
    /// responsibilities. Both states compared are refined alike and judged by the ELBO of all
    /// the data; a continual run's old tasks' batches are left alone by a move on a new
    /// task's component (the default).
    Touched,
}

/// Which batches memoVB's laps visit after the first lap of a round (the first visits all).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SweepScope {
    /// Every batch, every lap (bnpy's memoVB; [`KnowledgeConfig::exact`]).
    All,
    /// The batches the round's data went into (a new task's, or the ones it replaced): old
    /// tasks' batches, whose points did not change, are visited once per round (the default).
    Round,
}

/// Hyperparameters of the knowledge space, as read from a config file.
///
/// Defaults are the paper's (gamma0 = 5, sF = 1e-5, birth threshold 10 for the DPMM and 30 for the
/// HDP) and bnpy's (gamma1 = 1, kappa0 = 1e-4, nu0 = D + 2, ECovMat = 'eye').
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KnowledgeConfig {
    // Model.
    /// DPMM or HDP.
    pub model: ModelKind,
    /// Diagonal or full Gaussian components.
    pub obs: ObsKind,
    /// Stick-breaking concentration gamma0 (top level), `u_k ~ Beta(gamma1, gamma0)`.
    pub gamma0: f64,
    /// Stick-breaking first shape gamma1.
    pub gamma1: f64,
    /// HDP only: per-group (document) concentration alpha, `pi_j ~ DP(alpha, beta)`.
    pub alpha: f64,
    /// Scale of the prior's expected covariance, `E[Sigma] = sF * I`.
    pub sf: f64,
    /// Prior precision scale of the component means.
    pub kappa0: f64,
    // Inference.
    /// Fewest points a component born in a birth move must explain (None: 10 DPMM, 30 HDP).
    pub birth_threshold: Option<usize>,
    /// Number of memoVB batches the data are split into.
    pub batches: usize,
    /// Laps (passes over all batches) of memoVB.
    pub laps: usize,
    /// Birth / merge / delete moves on or off.
    pub moves: bool,
    /// Most new components one birth proposes.
    pub birth_max_fresh: usize,
    /// Full-data VB sweeps that refine a birth or delete proposal before it is judged.
    pub refine_iters: usize,
    /// Stop when no move was accepted and no count N_k moved by more than this in a lap.
    pub count_tol: f64,
    /// Also stop when no move was accepted and the whole-data ELBO changed by less than this
    /// fraction of its magnitude in a lap (0: off, the bnpy-exact laps of
    /// [`KnowledgeConfig::exact`]).
    pub elbo_tol: f64,
    /// A component whose birth was refused is proposed again only once its count N_k has
    /// moved by more than this fraction (bnpy's `b_minPercChangeInNumAtomsToReactivate`,
    /// 0.01; [`KnowledgeConfig::exact`] keeps the 1e-6 the reference tests were made with).
    pub birth_retry_change: f64,
    /// Which batches a move's refinement sweeps visit.
    pub refine: RefineScope,
    /// Which batches the laps after a round's first visit.
    pub sweep: SweepScope,
    /// Seed of the RNG used by birth proposals.
    pub seed: u64,
}

impl Default for KnowledgeConfig {
    fn default() -> Self {
        Self {
            model: ModelKind::Dpmm,
            obs: ObsKind::Diag,
            gamma0: 5.0,
            gamma1: 1.0,
            alpha: 0.5,
            sf: 1e-5,
            kappa0: 1e-4,
            birth_threshold: None,
            batches: 5,
            laps: 10,
            moves: true,
            birth_max_fresh: 10,
            refine_iters: 3,
            count_tol: 1e-3,
            elbo_tol: 1e-6,
            birth_retry_change: 0.01,
            refine: RefineScope::Touched,
            sweep: SweepScope::Round,
            seed: 0,
        }
    }
}

impl KnowledgeConfig {
    /// The same configuration with the laps the knowledge space ran before the fast path
    /// (the moves as the memoVB move tests were written for): no ELBO stop (`elbo_tol = 0`),
    /// refused births retried once their count moves by 1e-6 relative, refinement sweeps and
    /// laps over every batch. The default is the fast path, which stops earlier, retries less,
    /// refines only the batches a move touches and laps over the round's batches; both run the same local, global and move steps.
    pub fn exact(self) -> Self {
        Self {
            elbo_tol: 0.0,
            birth_retry_change: 1e-6,
            refine: RefineScope::All,
            sweep: SweepScope::All,
            ..self
        }
    }

    /// The birth threshold in effect: the configured one, or 10 (DPMM) / 30 (HDP).
    pub fn effective_birth_threshold(&self) -> usize {
        self.birth_threshold.unwrap_or(match self.model {
            ModelKind::Dpmm => 10,
            ModelKind::Hdp => 30,
        })
    }

    /// Checks every field; the error names the field and the value.
    pub fn validate(&self) -> Result<()> {
        fn positive(field: &'static str, v: f64) -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    field,
                    format!("must be finite and > 0, got {v}"),
                ))
            }
        }
        positive("gamma0", self.gamma0)?;
        positive("gamma1", self.gamma1)?;
        positive("alpha", self.alpha)?;
        positive("sf", self.sf)?;
        positive("kappa0", self.kappa0)?;
        if !(self.count_tol.is_finite() && self.count_tol >= 0.0) {
            return Err(Error::config(
                "count_tol",
                format!("must be finite and >= 0, got {}", self.count_tol),
            ));
        }
        for (field, v) in [
            ("elbo_tol", self.elbo_tol),
            ("birth_retry_change", self.birth_retry_change),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(
                    field,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        if self.birth_threshold == Some(0) {
            return Err(Error::config("birth_threshold", "must be >= 1, got 0"));
        }
        if self.batches == 0 {
            return Err(Error::config("batches", "must be >= 1, got 0"));
        }
        if self.laps == 0 {
            return Err(Error::config("laps", "must be >= 1, got 0"));
        }
        if self.birth_max_fresh < 2 {
            return Err(Error::config(
                "birth_max_fresh",
                format!("must be >= 2, got {}", self.birth_max_fresh),
            ));
        }
        Ok(())
    }
}
