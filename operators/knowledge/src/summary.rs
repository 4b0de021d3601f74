//! Sufficient statistics of a set of points under soft assignments (bnpy's `SuffStatBag`).
//!
//! One row per component: the expected count `N_k`, the sum `sum_n r_nk x_n`, the second moment
//! (`sum_n r_nk x_n^2` per dimension for the diagonal model, `sum_n r_nk x_n x_n^T` flattened
//! row-major for the full model) and the assignment entropy `-sum_n r_nk ln r_nk`. Everything the
//! global step and the ELBO need, so memoVB can keep one of these per batch.

use ndarray::{Array1, Array2, ArrayView2, Axis, s};
use serde::{Deserialize, Serialize};

use crate::config::ObsKind;
use crate::error::{Error, Result};

/// Per-component sufficient statistics of one batch (or of all data, their sum).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Expected counts N_k, length K.
    pub n: Array1<f64>,
    /// Weighted sums of x, K x D.
    pub x: Array2<f64>,
    /// Weighted second moments, K x D (diagonal) or K x D*D (full, row-major).
    pub xx: Array2<f64>,
    /// Assignment entropy per component, `-sum_n r_nk ln r_nk`, length K.
    pub entropy: Array1<f64>,
}

/// Width of a second-moment row: D (diagonal) or D*D (full).
pub fn second_moment_width(kind: ObsKind, d: usize) -> usize {
    match kind {
        ObsKind::Diag => d,
        ObsKind::Full => d * d,
    }
}

impl Summary {
    /// All-zero statistics for `k` components in `d` dimensions.
    pub fn zeros(kind: ObsKind, k: usize, d: usize) -> Self {
        Self {
            n: Array1::zeros(k),
            x: Array2::zeros((k, d)),
            xx: Array2::zeros((k, second_moment_width(kind, d))),
            entropy: Array1::zeros(k),
        }
    }

    /// Statistics of points `x` (N x D) under responsibilities `resp` (N x K).
    pub fn from_resp(kind: ObsKind, x: ArrayView2<f64>, resp: ArrayView2<f64>) -> Result<Self> {
        let (n, d) = x.dim();
        if resp.nrows() != n {
            return Err(Error::input(format!(
                "responsibilities have {} rows but the batch has {n} points",
                resp.nrows()
            )));
        }
        let k = resp.ncols();
        let counts = resp.sum_axis(Axis(0));
        let sx = resp.t().dot(&x);
        let xx = match kind {
            ObsKind::Diag => {
                let x2 = x.mapv(|v| v * v);
                resp.t().dot(&x2)
            }
            ObsKind::Full => {
                // Outer products of every point, N x D*D, then one product with resp.
                let mut outer = Array2::<f64>::zeros((n, d * d));
                for (i, row) in x.outer_iter().enumerate() {
                    let mut o = outer.row_mut(i);
                    for a in 0..d {
                        for b in 0..d {
                            o[a * d + b] = row[a] * row[b];
                        }
                    }
                }
                resp.t().dot(&outer)
            }
        };
        let mut entropy = Array1::<f64>::zeros(k);
        // Most entries sit exactly at the local step's floor: their term is a constant.
        let floor_term = crate::vb::RESP_FLOOR * crate::vb::RESP_FLOOR.ln();
        for row in resp.outer_iter() {
            for (h, &r) in entropy.iter_mut().zip(row.iter()) {
                if r == crate::vb::RESP_FLOOR {
                    *h -= floor_term;
                } else if r > 0.0 {
                    *h -= r * r.ln();
                }
            }
        }
        Ok(Self {
            n: counts,
            x: sx,
            xx,
            entropy,
        })
    }

    /// Number of components K.
    pub fn k(&self) -> usize {
        self.n.len()
    }

    /// Dimension D.
    pub fn d(&self) -> usize {
        self.x.ncols()
    }

    /// Total count sum_k N_k.
    pub fn total(&self) -> f64 {
        self.n.sum()
    }

    /// `self += other` (same K and D).
    pub fn add_assign(&mut self, other: &Summary) -> Result<()> {
        self.check_same_shape(other)?;
        self.n += &other.n;
        self.x += &other.x;
        self.xx += &other.xx;
        self.entropy += &other.entropy;
        Ok(())
    }

    /// `self -= other` (same K and D).
    pub fn sub_assign(&mut self, other: &Summary) -> Result<()> {
        self.check_same_shape(other)?;
        self.n -= &other.n;
        self.x -= &other.x;
        self.xx -= &other.xx;
        self.entropy -= &other.entropy;
        Ok(())
    }

    fn check_same_shape(&self, other: &Summary) -> Result<()> {
        if self.n.len() != other.n.len()
            || self.x.dim() != other.x.dim()
            || self.xx.dim() != other.xx.dim()
        {
            return Err(Error::input(format!(
                "summary shapes differ: K={} D={} vs K={} D={}",
                self.k(),
                self.d(),
                other.k(),
                other.d()
            )));
        }
        Ok(())
    }

    /// Components reordered (or subset) by `order`: new row i is old row `order[i]`.
    pub fn select(&self, order: &[usize]) -> Self {
        Self {
            n: self.n.select(Axis(0), order),
            x: self.x.select(Axis(0), order),
            xx: self.xx.select(Axis(0), order),
            entropy: self.entropy.select(Axis(0), order),
        }
    }

    /// Component `b` folded into component `a` and removed; `merged_entropy` replaces the entropy
    /// of the merged component (it is not the sum: `-(r_a + r_b) ln(r_a + r_b)` is smaller).
    pub fn merge(&self, a: usize, b: usize, merged_entropy: f64) -> Self {
        let mut out = self.clone();
        let (n_b, x_b, xx_b) = (
            self.n[b],
            self.x.row(b).to_owned(),
            self.xx.row(b).to_owned(),
        );
        out.n[a] += n_b;
        {
            let mut row = out.x.row_mut(a);
            row += &x_b;
        }
        {
            let mut row = out.xx.row_mut(a);
            row += &xx_b;
        }
        out.entropy[a] = merged_entropy;
        let keep: Vec<usize> = (0..self.k()).filter(|&k| k != b).collect();
        out.select(&keep)
    }

    /// Statistics with `extra` zero components appended.
    pub fn with_extra(&self, extra: usize) -> Self {
        let k = self.k();
        let mut out = Summary {
            n: Array1::zeros(k + extra),
            x: Array2::zeros((k + extra, self.x.ncols())),
            xx: Array2::zeros((k + extra, self.xx.ncols())),
            entropy: Array1::zeros(k + extra),
        };
        out.n.slice_mut(s![..k]).assign(&self.n);
        out.x.slice_mut(s![..k, ..]).assign(&self.x);
        out.xx.slice_mut(s![..k, ..]).assign(&self.xx);
        out.entropy.slice_mut(s![..k]).assign(&self.entropy);
        out
    }
}
