//! The fit report written by `stellar knowledge`: K, N_k, means, variances, sticks, and the ELBO
//! with its terms per iteration.

use serde::{Deserialize, Serialize};

use crate::config::{KnowledgeConfig, ModelKind, ObsKind};
use crate::vb::{DpmmModel, ElboTerms, IterRecord};

/// Format version of [`FitReport`].
pub const REPORT_FORMAT: u32 = 1;

/// Stick posteriors and expected weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SticksReport {
    /// eta1_k.
    pub eta1: Vec<f64>,
    /// eta0_k.
    pub eta0: Vec<f64>,
    /// E[pi_k].
    pub weights: Vec<f64>,
}

/// HDP extras: per-group topic weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HdpReport {
    /// Group labels, in id order.
    pub groups: Vec<String>,
    /// E[pi_jk], groups x K.
    pub group_weights: Vec<Vec<f64>>,
    /// Task-level mean per group (paper Eq. mu_task).
    pub task_means: Vec<Vec<f64>>,
    /// Task-level standard deviation per group (paper Eq. sigma_task).
    pub task_sigmas: Vec<Vec<f64>>,
}

/// Everything a fit produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// [`REPORT_FORMAT`].
    pub format: u32,
    /// DPMM or HDP.
    pub model: ModelKind,
    /// Diagonal or full.
    pub obs: ObsKind,
    /// Configuration used.
    pub config: KnowledgeConfig,
    /// Number of latents.
    pub n: usize,
    /// Latent dimension.
    pub d: usize,
    /// Number of components.
    pub k: usize,
    /// N_k.
    pub counts: Vec<f64>,
    /// Posterior means.
    pub means: Vec<Vec<f64>>,
    /// Diagonal of E[Sigma_k].
    pub variances: Vec<Vec<f64>>,
    /// Sticks.
    pub sticks: SticksReport,
    /// Final ELBO.
    pub elbo: ElboTerms,
    /// ELBO and counts per iteration (full-batch VB) or lap (memoVB).
    pub history: Vec<IterRecord>,
    /// HDP extras.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hdp: Option<HdpReport>,
}

impl FitReport {
    /// Report of a DP mixture fit.
    pub fn from_dpmm(
        cfg: &KnowledgeConfig,
        model: &DpmmModel,
        counts: &[f64],
        elbo: ElboTerms,
        history: Vec<IterRecord>,
    ) -> Self {
        let rows =
            |a: &ndarray::Array2<f64>| a.outer_iter().map(|r| r.to_vec()).collect::<Vec<_>>();
        Self {
            format: REPORT_FORMAT,
            model: cfg.model,
            obs: model.kind(),
            config: cfg.clone(),
            n: counts.iter().sum::<f64>().round() as usize,
            d: model.d(),
            k: model.k(),
            counts: counts.to_vec(),
            means: rows(&model.obs.m),
            variances: rows(&model.obs.expected_variances()),
            sticks: SticksReport {
                eta1: model.sticks.eta1.to_vec(),
                eta0: model.sticks.eta0.to_vec(),
                weights: model.sticks.expected_weights().to_vec(),
            },
            elbo,
            history,
            hdp: None,
        }
    }

    /// A short human-readable summary: K, the ELBO and its terms, and each component's count,
    /// weight and mean.
    pub fn summary(&self) -> String {
        let mut out = format!(
            "{:?} ({:?}) on {} latents of D = {}: K = {}, ELBO = {:.6} (data {:.4}, alloc {:.4}, entropy {:.4}), {} iterations\n",
            self.model,
            self.obs,
            self.n,
            self.d,
            self.k,
            self.elbo.total,
            self.elbo.data,
            self.elbo.alloc,
            self.elbo.entropy,
            self.history.len()
        );
        for k in 0..self.k {
            let mean: Vec<String> = self.means[k]
                .iter()
                .take(4)
                .map(|v| format!("{v:.3}"))
                .collect();
            let more = if self.d > 4 { ", ..." } else { "" };
            out.push_str(&format!(
                "  component {k:>3}: N = {:>10.2}  weight = {:.4}  mean = [{}{more}]\n",
                self.counts[k],
                self.sticks.weights[k],
                mean.join(", ")
            ));
        }
        if let Some(h) = &self.hdp {
            for (j, g) in h.groups.iter().enumerate() {
                let top = crate::policy::KnowledgeIndex::top_k(&h.group_weights[j], 3);
                let t: Vec<String> = top
                    .iter()
                    .map(|&k| format!("{k}:{:.2}", h.group_weights[j][k]))
                    .collect();
                out.push_str(&format!("  group {g}: top topics {}\n", t.join(" ")));
            }
        }
        out
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> crate::Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Reads a report written by [`FitReport::to_json`] (checks the format version).
    pub fn from_json(text: &str) -> crate::Result<Self> {
        let r: Self = serde_json::from_str(text)?;
        if r.format != REPORT_FORMAT {
            return Err(crate::Error::input(format!(
                "fit report format {} is not the supported {REPORT_FORMAT}",
                r.format
            )));
        }
        Ok(r)
    }

    /// Reads a report file.
    pub fn load(path: &std::path::Path) -> crate::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| crate::Error::Io {
            source,
            path: path.to_path_buf(),
        })?;
        Self::from_json(&text).map_err(|e| crate::Error::File {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
    }
}
