//! Running per-dimension statistics (min, max, mean, std, count) for `stats.json` and the
//! per-episode `stats/...` columns.

use serde_json::{Value, json};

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
}
