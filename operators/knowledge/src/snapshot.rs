//! A serialisable, versioned snapshot of the knowledge space: what the policy reads.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{ModelKind, ObsKind};
use crate::error::{Error, Result};
use crate::vb::{DpmmModel, ElboTerms};

/// Format version of [`KnowledgeSnapshot`]; bumped on incompatible changes.
pub const SNAPSHOT_FORMAT: u32 = 1;

/// The knowledge space at one moment: K components with their counts, means, variances and
/// stick weights `E[pi_k]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnowledgeSnapshot {
    /// [`SNAPSHOT_FORMAT`] of the writer.
    pub format: u32,
    /// Monotone version of the knowledge space (bumped by every memoVB lap).
    pub version: u64,
    /// DPMM or HDP.
    pub model: ModelKind,
    /// Diagonal or full components.
    pub obs: ObsKind,
    /// Number of components.
    pub k: usize,
    /// Latent dimension.
    pub d: usize,
    /// Expected counts N_k.
    pub counts: Vec<f64>,
    /// Posterior means `m_k`, K rows of D.
    pub means: Vec<Vec<f64>>,
    /// Diagonal of `E[Sigma_k]`, K rows of D.
    pub variances: Vec<Vec<f64>>,
    /// Full `E[Sigma_k]` row-major (D*D), full model only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariances: Option<Vec<Vec<f64>>>,
    /// Stick weights `E[pi_k]` (sum < 1: the rest is the mass of unseen components).
    pub weights: Vec<f64>,
    /// ELBO of the fit, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elbo: Option<ElboTerms>,
    /// Stable id of every component (kept through births, merges, deletes and reorders; see
    /// [`crate::slots`]); empty in snapshots written before components had ids.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ids: Vec<u64>,
    /// The row of the policy's knowledge-embedding table each component holds (None: it is
    /// not among the heaviest the table has room for); empty when not assigned (then
    /// [`KnowledgeSnapshot::for_table`] falls back to positions).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slots: Vec<Option<usize>>,
}

impl KnowledgeSnapshot {
    /// The components a policy table of `rows` rows holds, each with its slot: those with a
    /// slot below `rows`, in their order. A snapshot without slots (older files, spaces with
    /// no table size) keeps its `rows` heaviest as [`KnowledgeSnapshot::heaviest`] does and
    /// gives them slots 0, 1, ... in order, the positional indexing of before.
    pub fn for_table(&self, rows: usize) -> KnowledgeSnapshot {
        if self.slots.len() == self.k && self.slots.iter().any(|s| s.is_some_and(|s| s < rows)) {
            let keep: Vec<usize> = (0..self.k)
                .filter(|&i| self.slots[i].is_some_and(|s| s < rows))
                .collect();
            return self.select(&keep);
        }
        let mut table = self.heaviest(rows);
        table.slots = (0..table.k).map(Some).collect();
        table
    }

    /// The components at positions `keep` (increasing), with everything per component.
    fn select(&self, keep: &[usize]) -> KnowledgeSnapshot {
        let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<_>>();
        let pick_rows = |v: &[Vec<f64>]| keep.iter().map(|&i| v[i].clone()).collect::<Vec<_>>();
        let pick_if = |n: usize| n == self.k;
        KnowledgeSnapshot {
            k: keep.len(),
            counts: pick(&self.counts),
            means: pick_rows(&self.means),
            variances: pick_rows(&self.variances),
            covariances: self.covariances.as_deref().map(pick_rows),
            weights: pick(&self.weights),
            ids: if pick_if(self.ids.len()) {
                keep.iter().map(|&i| self.ids[i]).collect()
            } else {
                Vec::new()
            },
            slots: if pick_if(self.slots.len()) {
                keep.iter().map(|&i| self.slots[i]).collect()
            } else {
                Vec::new()
            },
            ..self.clone()
        }
    }

    /// The `k` heaviest components (by weight), in their original order; a copy of `self`
    /// when it has at most `k`. The policy's knowledge embedding has a fixed number of
    /// component slots while memoVB may hold more: the lightest are then left out of the prior,
    /// their mass joining the unseen remainder (the weights are not renormalised).
    pub fn heaviest(&self, k: usize) -> KnowledgeSnapshot {
        if self.k <= k {
            return self.clone();
        }
        let mut order: Vec<usize> = (0..self.k).collect();
        order.sort_by(|&a, &b| self.weights[b].total_cmp(&self.weights[a]).then(a.cmp(&b)));
        let mut keep: Vec<usize> = order.into_iter().take(k).collect();
        keep.sort_unstable();
        self.select(&keep)
    }

    /// Snapshot of a fitted DP mixture.
    pub fn from_dpmm(
        model: &DpmmModel,
        counts: &[f64],
        version: u64,
        elbo: Option<ElboTerms>,
    ) -> Self {
        let k = model.k();
        let rows =
            |a: &ndarray::Array2<f64>| a.outer_iter().map(|r| r.to_vec()).collect::<Vec<_>>();
        Self {
            format: SNAPSHOT_FORMAT,
            version,
            model: ModelKind::Dpmm,
            obs: model.kind(),
            k,
            d: model.d(),
            counts: counts.to_vec(),
            means: rows(&model.obs.m),
            variances: rows(&model.obs.expected_variances()),
            covariances: match model.kind() {
                ObsKind::Full => Some(rows(&model.obs.expected_covariances())),
                ObsKind::Diag => None,
            },
            weights: model.sticks.expected_weights().to_vec(),
            elbo,
            ids: Vec::new(),
            slots: Vec::new(),
        }
    }

    /// The same snapshot with each component's id and slot (see [`crate::slots`]).
    pub fn with_identity(mut self, ids: Vec<u64>, slots: Vec<Option<usize>>) -> Self {
        self.ids = ids;
        self.slots = slots;
        self
    }

    /// Checks shapes, finiteness and the format version.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::input(format!("snapshot: {m}")));
        if self.format != SNAPSHOT_FORMAT {
            return bad(format!(
                "format {} is not the supported {SNAPSHOT_FORMAT}",
                self.format
            ));
        }
        if self.k == 0 || self.d == 0 {
            return bad(format!("k = {} and d = {} must be >= 1", self.k, self.d));
        }
        let rows_ok =
            |v: &Vec<Vec<f64>>, w: usize| v.len() == self.k && v.iter().all(|r| r.len() == w);
        if self.counts.len() != self.k || self.weights.len() != self.k {
            return bad(format!("counts/weights must have k = {} entries", self.k));
        }
        if !rows_ok(&self.means, self.d) || !rows_ok(&self.variances, self.d) {
            return bad(format!(
                "means/variances must be {} rows of {}",
                self.k, self.d
            ));
        }
        if let Some(c) = &self.covariances
            && !rows_ok(c, self.d * self.d)
        {
            return bad(format!(
                "covariances must be {} rows of {}",
                self.k,
                self.d * self.d
            ));
        }
        let all = self
            .means
            .iter()
            .chain(self.variances.iter())
            .flatten()
            .chain(self.weights.iter());
        if all.clone().any(|v| !v.is_finite()) {
            return bad("non-finite value".into());
        }
        if !self.ids.is_empty() && self.ids.len() != self.k {
            return bad(format!("ids must be empty or have k = {} entries", self.k));
        }
        if !self.slots.is_empty() && self.slots.len() != self.k {
            return bad(format!(
                "slots must be empty or have k = {} entries",
                self.k
            ));
        }
        let mut held: Vec<usize> = self.slots.iter().flatten().copied().collect();
        held.sort_unstable();
        if held.windows(2).any(|w| w[0] == w[1]) {
            return bad("two components hold the same slot".into());
        }
        let mut ids = self.ids.clone();
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) {
            return bad("two components have the same id".into());
        }
        if self.variances.iter().flatten().any(|&v| v <= 0.0)
            || self.weights.iter().any(|&w| w <= 0.0)
        {
            return bad("variances and weights must be > 0".into());
        }
        Ok(())
    }

    /// JSON text.
    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Parses and validates JSON text.
    pub fn from_json(text: &str) -> Result<Self> {
        let s: Self = serde_json::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Writes JSON to a file.
    pub fn save(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.to_json()?).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })
    }

    /// Reads and validates a JSON file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            source,
            path: path.to_path_buf(),
        })?;
        Self::from_json(&text).map_err(|e| Error::File {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
    }
}
