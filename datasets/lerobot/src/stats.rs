//! Running per-dimension statistics (min, max, mean, std, count) for `stats.json` and the
//! per-episode `stats/...` columns.

use std::path::Path;

use serde_json::{Value, json};

use crate::error::{Error, Result};

/// Per-dimension accumulator over frames.
#[derive(Clone, Debug)]
pub(crate) struct RunningStats {
    count: u64,
    sum: Vec<f64>,
    sumsq: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    /// Images report stats with shape (c, 1, 1), as LeRobot does.
    image: bool,
}

impl RunningStats {
    /// Statistics over vectors of width `dim`.
    pub(crate) fn new(dim: usize) -> Self {
        Self {
            count: 0,
            sum: vec![0.0; dim],
            sumsq: vec![0.0; dim],
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            image: false,
        }
    }

    /// Per-channel statistics of images in [0, 1] (pixel / 255).
    pub(crate) fn new_image(channels: usize) -> Self {
        Self {
            image: true,
            ..Self::new(channels)
        }
    }

    /// Adds one frame's vector.
    pub(crate) fn push(&mut self, v: &[f64]) {
        self.count += 1;
        for (d, &x) in v.iter().enumerate().take(self.sum.len()) {
            self.sum[d] += x;
            self.sumsq[d] += x * x;
            self.min[d] = self.min[d].min(x);
            self.max[d] = self.max[d].max(x);
        }
    }

    /// Adds one frame's HWC image: per-channel mean/variance over its pixels are folded in as
    /// one count, like LeRobot's per-frame image statistics.
    pub(crate) fn push_image(&mut self, data: &[u8], channels: usize) {
        let pixels = (data.len() / channels.max(1)) as f64;
        let mut s = vec![0.0; channels];
        let mut q = vec![0.0; channels];
        let mut lo = vec![f64::INFINITY; channels];
        let mut hi = vec![f64::NEG_INFINITY; channels];
        for px in data.chunks_exact(channels) {
            for c in 0..channels {
                let x = f64::from(px[c]) / 255.0;
                s[c] += x;
                q[c] += x * x;
                lo[c] = lo[c].min(x);
                hi[c] = hi[c].max(x);
            }
        }
        self.count += 1;
        for c in 0..channels.min(self.sum.len()) {
            self.sum[c] += s[c] / pixels;
            self.sumsq[c] += q[c] / pixels;
            self.min[c] = self.min[c].min(lo[c]);
            self.max[c] = self.max[c].max(hi[c]);
        }
    }

    /// Folds `other` into `self`.
    pub(crate) fn merge(&mut self, other: &Self) {
        self.count += other.count;
        for d in 0..self.sum.len() {
            self.sum[d] += other.sum[d];
            self.sumsq[d] += other.sumsq[d];
            self.min[d] = self.min[d].min(other.min[d]);
            self.max[d] = self.max[d].max(other.max[d]);
        }
    }

    /// Frames seen.
    pub(crate) fn count(&self) -> u64 {
        self.count
    }

    /// Per-dimension (min, max, mean, std); zeros when empty.
    pub(crate) fn summary(&self) -> [Vec<f64>; 4] {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self
            .sumsq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt())
            .collect();
        let fix = |v: &[f64]| {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        };
        [fix(&self.min), fix(&self.max), mean, std]
    }

    /// Rebuilds the accumulator from a `stats.json` entry written by [`Self::to_json`] (an
    /// appending writer continues from it): sums are `mean * count` and
    /// `(std^2 + mean^2) * count`, exact up to float rounding. `dim` is the expected width;
    /// errors name `path` and the field.
    pub(crate) fn from_json(
        path: &Path,
        key: &str,
        v: &Value,
        dim: usize,
        image: bool,
    ) -> Result<Self> {
        let field = |stat: &str| format!("{key}.{stat}");
        let vector = |stat: &str| -> Result<Vec<f64>> {
            let a = v
                .get(stat)
                .and_then(Value::as_array)
                .ok_or_else(|| Error::field(path, field(stat), "missing array"))?;
            // Image statistics are nested per channel as [[x]].
            let flat: Option<Vec<f64>> = a
                .iter()
                .map(|x| {
                    let mut x = x;
                    while let Some(inner) = x.as_array() {
                        x = inner.first()?;
                    }
                    x.as_f64()
                })
                .collect();
            let flat = flat.ok_or_else(|| Error::field(path, field(stat), "holds a non-number"))?;
            if flat.len() != dim {
                return Err(Error::field(
                    path,
                    field(stat),
                    format!("{} values, the feature has {dim}", flat.len()),
                ));
            }
            Ok(flat)
        };
        let count = v
            .get("count")
            .and_then(Value::as_array)
            .and_then(|a| a.first())
            .and_then(Value::as_u64)
            .ok_or_else(|| Error::field(path, field("count"), "missing [count]"))?;
        let mut s = if image {
            Self::new_image(dim)
        } else {
            Self::new(dim)
        };
        if count == 0 {
            return Ok(s);
        }
        let (min, max, mean, std) = (
            vector("min")?,
            vector("max")?,
            vector("mean")?,
            vector("std")?,
        );
        let n = count as f64;
        s.count = count;
        for d in 0..dim {
            s.sum[d] = mean[d] * n;
            s.sumsq[d] = (std[d] * std[d] + mean[d] * mean[d]) * n;
            s.min[d] = min[d];
            s.max[d] = max[d];
        }
        Ok(s)
    }

    /// The `stats.json` entry: `{min, max, mean, std, count}`.
    pub(crate) fn to_json(&self) -> Value {
        let [min, max, mean, std] = self.summary();
        let shape = |v: Vec<f64>| -> Value {
            if self.image {
                Value::Array(v.into_iter().map(|x| json!([[x]])).collect())
            } else {
                json!(v)
            }
        };
        json!({
            "min": shape(min),
            "max": shape(max),
            "mean": shape(mean),
            "std": shape(std),
            "count": [self.count],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_closed_form() {
        let mut s = RunningStats::new(2);
        for v in [[1.0, -2.0], [3.0, 0.0], [5.0, 2.0]] {
            s.push(&v);
        }
        let [min, max, mean, std] = s.summary();
        assert_eq!(min, vec![1.0, -2.0]);
        assert_eq!(max, vec![5.0, 2.0]);
        assert_eq!(mean, vec![3.0, 0.0]);
        // Population std of {1,3,5} and {-2,0,2} is sqrt(8/3).
        let want = (8.0f64 / 3.0).sqrt();
        assert!((std[0] - want).abs() < 1e-12 && (std[1] - want).abs() < 1e-12);
    }

    #[test]
    fn merge_equals_single_pass() {
        let data = [[0.5], [1.5], [4.0], [-1.0]];
        let mut all = RunningStats::new(1);
        let (mut a, mut b) = (RunningStats::new(1), RunningStats::new(1));
        for (i, v) in data.iter().enumerate() {
            all.push(v);
            if i < 2 { a.push(v) } else { b.push(v) }
        }
        a.merge(&b);
        assert_eq!(a.summary(), all.summary());
        assert_eq!(a.count(), 4);
    }

    #[test]
    fn json_round_trip_continues_the_sums() -> Result<()> {
        let (mut a, mut b, mut all) = (
            RunningStats::new_image(3),
            RunningStats::new_image(3),
            RunningStats::new_image(3),
        );
        let px = |k: u8| -> Vec<u8> { (0..12).map(|i| i * 7 + k).collect() };
        for k in 0..6 {
            all.push_image(&px(k), 3);
            if k < 3 {
                a.push_image(&px(k), 3)
            } else {
                b.push_image(&px(k), 3)
            }
        }
        let mut back =
            RunningStats::from_json(Path::new("stats.json"), "cam", &a.to_json(), 3, true)?;
        back.merge(&b);
        assert_eq!(back.count(), 6);
        for (x, y) in back.summary().iter().zip(all.summary().iter()) {
            for (p, q) in x.iter().zip(y) {
                assert!((p - q).abs() < 1e-12, "{p} vs {q}");
            }
        }
        let err = RunningStats::from_json(Path::new("stats.json"), "cam", &a.to_json(), 4, true)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("cam.min") && err.contains("stats.json"),
            "{err}"
        );
        Ok(())
    }
}
