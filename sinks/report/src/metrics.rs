//! FWT, NBT, AUC and Final SR, exactly as the Stellar paper's appendix ("Metrics Formulations")
//! defines them, following LIBERO (Liu et al. 2023).
//!
//! With `M` learned tasks and `R` 1-based:
//!
//! - `FWT = 1/M sum_m R[m,m]`
//! - `NBT = 1/M sum_m 1/(M-m) sum_{q>m} (R[m,m] - R[q,m])`
//! - `AUC = 1/M sum_m 1/(M-m+1) (R[m,m] + sum_{q>m} R[q,m])`
//! - `Final SR = 1/M sum_j R[M,j]`
//!
//! The `m = M` term of NBT is `0/0`: the last task has no later stage in which to be forgotten.
//! We count that term as 0 and keep the paper's `1/M` in front (we do not renormalise by
//! `1/(M-1)`), so a run with one task has NBT 0 and NBT is comparable across runs of equal `M`.
//!
//! When R holds offline action errors ([`crate::Measure::ActionError`], lower is better) the
//! same formulas give FWT, AUC and "Final SR" as mean errors, and NBT keeps its meaning,
//! positive when a task got worse: `1/M sum_m 1/(M-m) sum_{q>m} (R[q,m] - R[m,m])`.
//!
//! A joint matrix (the multitask upper bound: one model trained on all tasks at once, one row)
//! has no moment at which each task was just learned and no later stages, so FWT and NBT are
//! undefined there: they are NaN, which the renderings show as `n/a`. Every task's curve is its
//! one final evaluation, so AUC = Final SR = the mean of the row.

use crate::matrix::SuccessMatrix;
use crate::measure::Measure;

/// The four continual-learning metrics of one run, as rates in `[0, 1]` (NBT may be negative
/// when later tasks improve earlier ones).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClMetrics {
    /// Forward transfer: mean success on each task right after learning it (NaN for a joint
    /// matrix).
    pub fwt: f64,
    /// Negative backward transfer: mean drop on each task after later tasks are learned (NaN
    /// for a joint matrix).
    pub nbt: f64,
    /// Area under the success-rate curve of each task from the moment it was learned.
    pub auc: f64,
    /// Mean success over all tasks after learning the last one.
    pub final_sr: f64,
    /// What the matrix's cells measured: success rates, or action errors (then the four are
    /// errors, NBT a rise of error; see the module documentation).
    #[serde(default)]
    pub measure: Measure,
}

impl ClMetrics {
    /// Computes the metrics over the `M = R.stages()` tasks learned so far (for a joint matrix
    /// over all its tasks, FWT and NBT NaN: see the module documentation).
    pub fn from_matrix(r: &SuccessMatrix) -> Self {
        if r.is_joint() {
            let n = r.tasks().len();
            let sr = (0..n).filter_map(|j| r.get(0, j)).sum::<f64>() / n as f64;
            return Self {
                fwt: f64::NAN,
                nbt: f64::NAN,
                auc: sr,
                final_sr: sr,
                measure: r.measure(),
            };
        }
        let m = r.stages();
        let mf = m as f64;
        let sign = if r.measure().higher_is_better() {
            1.0
        } else {
            -1.0
        };
        let mut fwt = 0.0;
        let mut nbt = 0.0;
        let mut auc = 0.0;
        for t in 0..m {
            let diag = r.learned(t, t);
            fwt += diag;
            let later: Vec<f64> = (t + 1..m).map(|q| r.learned(q, t)).collect();
            if !later.is_empty() {
                // Forgetting is a drop of success, or a rise of error: NBT > 0 means worse.
                let worse = |v: &f64| sign * (diag - v);
                nbt += later.iter().map(worse).sum::<f64>() / later.len() as f64;
            }
            auc += (diag + later.iter().sum::<f64>()) / (later.len() + 1) as f64;
        }
        let final_sr = (0..m).map(|j| r.learned(m - 1, j)).sum::<f64>() / mf;
        Self {
            fwt: fwt / mf,
            nbt: nbt / mf,
            auc: auc / mf,
            final_sr,
            measure: r.measure(),
        }
    }

    /// The metrics in the order FWT, NBT, AUC, Final SR.
    pub fn as_array(&self) -> [f64; 4] {
        [self.fwt, self.nbt, self.auc, self.final_sr]
    }

    /// The metrics from `[FWT, NBT, AUC, Final SR]` measured as `measure`.
    pub fn from_array(a: [f64; 4], measure: Measure) -> Self {
        Self {
            fwt: a[0],
            nbt: a[1],
            auc: a[2],
            final_sr: a[3],
            measure,
        }
    }
}

/// Mean and standard deviation of the metrics over seeds.
///
/// The standard deviation is the sample one (`n - 1` in the denominator), and 0 for one seed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricSummary {
    /// Per-metric mean over seeds.
    pub mean: ClMetrics,
    /// Per-metric sample standard deviation over seeds.
    pub std: ClMetrics,
    /// How many seeds went in.
    pub seeds: usize,
    /// 95% intervals bootstrapped over seeds and episodes, when the per-episode values are
    /// known ([`crate::bootstrap_metrics`]).
    #[serde(default)]
    pub ci: Option<crate::MetricIntervals>,
    /// 95% Student-t intervals over the seeds (two or more; [`crate::seed_intervals`]): the
    /// headline interval.
    #[serde(default)]
    pub seed_t: Option<crate::MetricIntervals>,
}

impl MetricSummary {
    /// Summarises the metrics of several seeds (which measured the same: the first seed's
    /// measure is the summary's). `None` for an empty slice.
    pub fn over_seeds(runs: &[ClMetrics]) -> Option<Self> {
        let measure = runs.first()?.measure;
        let n = runs.len() as f64;
        let mut mean = [0.0; 4];
        for run in runs {
            for (acc, v) in mean.iter_mut().zip(run.as_array()) {
                *acc += v / n;
            }
        }
        let mut std = [0.0; 4];
        if runs.len() > 1 {
            for run in runs {
                for ((acc, v), mu) in std.iter_mut().zip(run.as_array()).zip(mean) {
                    *acc += (v - mu).powi(2) / (n - 1.0);
                }
            }
            std.iter_mut().for_each(|s| *s = s.sqrt());
        }
        Some(Self {
            mean: ClMetrics::from_array(mean, measure),
            std: ClMetrics::from_array(std, measure),
            seeds: runs.len(),
            ci: None,
            seed_t: crate::seeds::seed_intervals(runs),
        })
    }
}
