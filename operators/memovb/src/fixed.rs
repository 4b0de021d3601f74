//! Exact fixed-point encoding of memoVB summaries.
//!
//! f64 sums do not cancel on retraction (`(a + b) - a != b` in general), so a global summary kept
//! as `SS - SS_old[b] + SS_new[b]` in floats drifts. Each statistic is instead rounded once to an
//! `i128` with [`FRAC_BITS`] fractional bits; from then on every sum, retraction and re-sharding
//! is integer arithmetic, exactly associative and commutative, and `i128` is a differential
//! dataflow difference type (`Semigroup + Monoid + Abelian`).

use serde::{Deserialize, Serialize};
use stellar_knowledge::{ObsKind, Summary};

use crate::error::{Error, Result};

/// Fractional bits: resolution 2^-64 ≈ 5e-20, range ±2^62 ≈ 4.6e18 (room for 2^64 batch sums).
pub const FRAC_BITS: u32 = 64;
const SCALE: f64 = 18_446_744_073_709_551_616.0; // 2^64
const LIMIT: f64 = 4_611_686_018_427_387_904.0; // 2^62

/// Which statistic of which component.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct StatKey {
    /// Component index.
    pub comp: u32,
    /// Slot: 0 = N_k, 1..=D = sum x, then the second moment (D or D*D), then the entropy.
    pub slot: u32,
}

/// Rounds `v` to fixed point.
pub fn to_fixed(v: f64, what: impl FnOnce() -> String) -> Result<i128> {
    if !v.is_finite() || v.abs() >= LIMIT {
        return Err(Error::Unrepresentable {
            what: what(),
            value: v,
        });
    }
    // Multiplying by a power of two is exact; one rounding to an integer.
    Ok((v * SCALE).round() as i128)
}

/// Back to f64 (one rounding).
pub fn from_fixed(v: i128) -> f64 {
    v as f64 / SCALE
}

/// Slots per component for a layout.
pub fn slots(kind: ObsKind, d: usize) -> usize {
    let w = match kind {
        ObsKind::Diag => d,
        ObsKind::Full => d * d,
    };
    1 + d + w + 1
}

/// Every non-zero statistic of a summary as `(key, fixed value)`.
pub fn encode(ss: &Summary) -> Result<Vec<(StatKey, i128)>> {
    let (k, d, w) = (ss.k(), ss.d(), ss.xx.ncols());
    let mut out = Vec::with_capacity(k * (2 + d + w));
    for c in 0..k {
        let comp = c as u32;
        let mut push = |slot: usize, v: f64| -> Result<()> {
            let f = to_fixed(v, || format!("component {c} slot {slot}"))?;
            if f != 0 {
                out.push((
                    StatKey {
                        comp,
                        slot: slot as u32,
                    },
                    f,
                ));
            }
            Ok(())
        };
        push(0, ss.n[c])?;
        for a in 0..d {
            push(1 + a, ss.x[[c, a]])?;
        }
        for a in 0..w {
            push(1 + d + a, ss.xx[[c, a]])?;
        }
        push(1 + d + w, ss.entropy[c])?;
    }
    Ok(out)
}

/// A summary from fixed-point statistics (missing keys are zero; K = largest component + 1,
/// at least `min_k`).
pub fn decode<'a>(
    kind: ObsKind,
    d: usize,
    min_k: usize,
    entries: impl IntoIterator<Item = (&'a StatKey, &'a i128)>,
) -> Summary {
    let entries: Vec<(&StatKey, &i128)> = entries.into_iter().collect();
    let k = entries
        .iter()
        .map(|(key, _)| key.comp as usize + 1)
        .max()
        .unwrap_or(0)
        .max(min_k);
    let mut ss = Summary::zeros(kind, k, d);
    let w = ss.xx.ncols();
    for (key, &v) in entries {
        let (c, s) = (key.comp as usize, key.slot as usize);
        let f = from_fixed(v);
        if s == 0 {
            ss.n[c] = f;
        } else if s <= d {
            ss.x[[c, s - 1]] = f;
        } else if s <= d + w {
            ss.xx[[c, s - 1 - d]] = f;
        } else if s == d + w + 1 {
            ss.entropy[c] = f;
        }
    }
    ss
}
