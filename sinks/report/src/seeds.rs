//! 95% intervals that count seeds: the Student-t interval of a mean over per-seed values, and
//! of a paired difference over per-seed differences.
//!
//! A run's metric is one draw from the distribution of what the method does with a new seed;
//! with `n` seeds the interval `mean ± t(0.975, n - 1) s / sqrt(n)` has 95% coverage when that
//! distribution is roughly normal. The bootstrap of [`crate::bootstrap_metrics`] resamples the
//! same few seeds with replacement and so, with 3 seeds, cannot see more spread than the 3
//! show: its intervals come out narrower, which is why the t interval is the headline and the
//! bootstrap is reported beside it as what it is (a resampling of these seeds and episodes).

use crate::bootstrap::{Interval, IntervalMethod, MetricIntervals};
use crate::metrics::ClMetrics;

/// The 95% Student-t interval of the mean of `values` (one per seed); `None` with fewer than
/// two values (one seed says nothing about seed-to-seed spread). NaN values (a metric that
/// does not apply) give `None` too.
pub fn t_interval(values: &[f64]) -> Option<Interval> {
    let n = values.len();
    if n < 2 || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = student_t_quantile(0.975, (n - 1) as f64) * (var / n as f64).sqrt();
    Some(Interval {
        mean,
        lo: mean - half,
        hi: mean + half,
    })
}

/// The four metrics' t intervals over seeds (`runs[k]` is seed k's metrics); `None` with
/// fewer than two seeds. An undefined metric (FWT and NBT of the multitask bound) is NaN.
pub fn seed_intervals(runs: &[ClMetrics]) -> Option<MetricIntervals> {
    let first = runs.first()?;
    if runs.len() < 2 {
        return None;
    }
    let per_metric: [Interval; 4] = std::array::from_fn(|k| {
        let values: Vec<f64> = runs.iter().map(|r| r.as_array()[k]).collect();
        t_interval(&values).unwrap_or(Interval {
            mean: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
        })
    });
    Some(MetricIntervals {
        fwt: per_metric[0],
        nbt: per_metric[1],
        auc: per_metric[2],
        final_sr: per_metric[3],
        draws: 0,
        seeds: runs.len(),
        measure: first.measure,
        method: IntervalMethod::StudentT,
    })
}

/// The t intervals of the paired difference `a - b` over seeds: `a[k]` and `b[k]` ran with the
/// same seed, so the interval is the t interval of the `n` per-seed differences. `None` with
/// fewer than two pairs or unequal lengths.
pub fn paired_seed_intervals(a: &[ClMetrics], b: &[ClMetrics]) -> Option<MetricIntervals> {
    if a.len() != b.len() {
        return None;
    }
    let diffs: Vec<ClMetrics> = a
        .iter()
        .zip(b)
        .map(|(x, y)| {
            let (x, y) = (x.as_array(), y.as_array());
            ClMetrics::from_array(std::array::from_fn(|k| x[k] - y[k]), a[0].measure)
        })
        .collect();
    seed_intervals(&diffs)
}

/// The `p` quantile of Student's t distribution with `df` degrees of freedom (`0 < p < 1`,
/// `df > 0`), by bisection on the CDF to 1e-12.
pub fn student_t_quantile(p: f64, df: f64) -> f64 {
    if p == 0.5 {
        return 0.0;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, df);
    }
    // Bracket: the CDF at `hi` passes p (t(0.9999, 1) is about 3183).
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    while student_t_cdf(hi, df) < p {
        lo = hi;
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 * hi.max(1.0) {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Student's t CDF: `1 - I_x(df/2, 1/2) / 2` for `t >= 0`, with `x = df / (df + t^2)`.
pub fn student_t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * regularized_incomplete_beta(df / (df + t * t), 0.5 * df, 0.5);
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The regularized incomplete beta function `I_x(a, b)` by its continued fraction (Lentz),
/// using the symmetry `I_x(a, b) = 1 - I_{1-x}(b, a)` where that converges faster.
fn regularized_incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front =
        libm::lgamma(a + b) - libm::lgamma(a) - libm::lgamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_continued_fraction(x, a, b) / a
    } else {
        1.0 - ln_front.exp() * beta_continued_fraction(1.0 - x, b, a) / b
    }
}

fn beta_continued_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..500 {
        let m = f64::from(m);
        let m2 = 2.0 * m;
        // The even step, then the odd one, of the continued fraction.
        for aa in [
            m * (b - m) * x / ((a + m2 - 1.0) * (a + m2)),
            -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1.0)),
        ] {
            d = 1.0 + aa * d;
            if d.abs() < TINY {
                d = TINY;
            }
            c = 1.0 + aa / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            h *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}
