//! Resampling irregular joint streams onto the control-rate grid.
//!
//! State is interpolated linearly between the two surrounding samples (joint encoders sample
//! a continuous signal). Actions are held: the command in force at a grid time is the last one
//! issued at or before it, which is what a position-controlled joint executes.

/// One stream: samples `(time_ns, values)` sorted by time, every sample the same width.
pub type Series = [(u64, Vec<f64>)];

/// The grid `t0, t0 + period, ...` up to and including `t1`.
pub fn grid(t0: u64, t1: u64, period_ns: u64) -> Vec<u64> {
    if t1 < t0 || period_ns == 0 {
        return Vec::new();
    }
    (0..=(t1 - t0) / period_ns)
        .map(|k| t0 + k * period_ns)
        .collect()
}

/// Index of the last sample at or before `t`, if any.
fn last_at_or_before(series: &Series, t: u64) -> Option<usize> {
    series.partition_point(|(ts, _)| *ts <= t).checked_sub(1)
}

/// Linear interpolation of `series` at `t`; clamps to the end samples outside the series.
pub fn linear(series: &Series, t: u64) -> Vec<f64> {
    let Some(i) = last_at_or_before(series, t) else {
        return series.first().map(|s| s.1.clone()).unwrap_or_default();
    };
    let (ta, a) = &series[i];
    match series.get(i + 1) {
        Some((tb, b)) if *tb > *ta => {
            let w = (t - ta) as f64 / (tb - ta) as f64;
            a.iter().zip(b).map(|(x, y)| x + w * (y - x)).collect()
        }
        _ => a.clone(),
    }
}

/// Zero-order hold of `series` at `t`; before the first sample, the first sample.
pub fn hold(series: &Series, t: u64) -> Vec<f64> {
    let i = last_at_or_before(series, t).unwrap_or(0);
    series.get(i).map(|s| s.1.clone()).unwrap_or_default()
}

/// Index of the sample a zero-order hold takes at `t` in any time-sorted series (camera
/// frames): the last at or before `t`, before the first sample the first.
pub fn hold_index<T>(series: &[(u64, T)], t: u64) -> usize {
    series.partition_point(|(ts, _)| *ts <= t).saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series() -> Vec<(u64, Vec<f64>)> {
        vec![
            (100, vec![0.0, 10.0]),
            (200, vec![1.0, 20.0]),
            (400, vec![3.0, 0.0]),
        ]
    }

    #[test]
    fn grid_includes_both_ends_when_they_fall_on_it() {
        assert_eq!(grid(100, 400, 100), vec![100, 200, 300, 400]);
        assert_eq!(grid(100, 399, 100), vec![100, 200, 300]);
        assert!(grid(5, 4, 1).is_empty());
    }

    #[test]
    fn linear_matches_the_line_between_samples() {
        let s = series();
        assert_eq!(linear(&s, 150), vec![0.5, 15.0]);
        assert_eq!(linear(&s, 300), vec![2.0, 10.0]);
        assert_eq!(linear(&s, 200), vec![1.0, 20.0]);
        assert_eq!(linear(&s, 50), vec![0.0, 10.0]);
        assert_eq!(linear(&s, 900), vec![3.0, 0.0]);
    }

    #[test]
    fn hold_keeps_the_last_command() {
        let s = series();
        assert_eq!(hold(&s, 199), vec![0.0, 10.0]);
        assert_eq!(hold(&s, 200), vec![1.0, 20.0]);
        assert_eq!(hold(&s, 399), vec![1.0, 20.0]);
        assert_eq!(hold(&s, 0), vec![0.0, 10.0]);
        assert_eq!(hold_index(&s, 0), 0);
        assert_eq!(hold_index(&s, 200), 1);
        assert_eq!(hold_index(&s, 399), 1);
        assert_eq!(hold_index(&s, 401), 2);
    }
}
