//! Resampling irregular joint streams onto the control-rate grid.
//!
//! State is interpolated linearly between the two surrounding samples (joint encoders sample
//! a continuous signal). Actions are held: the command in force at a grid time is the last one
//! issued at or before it, which is what a position-controlled joint executes.

/// One stream: samples `(time_ns, values)` sorted by time, every sample the same width.
pub type Series = [(u64, Vec<f64>)];

/// Number of points of the grid `t0, t0 + period, ...` up to and including `t1`, computed
/// without building it (the caller checks it against its limit first).
pub fn grid_len(t0: u64, t1: u64, period_ns: u64) -> u64 {
    if t1 < t0 || period_ns == 0 {
        return 0;
    }
    ((t1 - t0) / period_ns).saturating_add(1)
}

/// The grid `t0, t0 + period, ...` up to and including `t1`, or `None` when it would have more
/// than `max_len` points (nothing is allocated then).
pub fn grid(t0: u64, t1: u64, period_ns: u64, max_len: u64) -> Option<Vec<u64>> {
    let n = grid_len(t0, t1, period_ns);
    if n > max_len {
        return None;
    }
    Some((0..n).map(|k| t0 + k * period_ns).collect())
}

/// The first gap between consecutive sample times that is too long: more than `max_gap_ns`,
/// or more than `max_periods` times the median of the positive intervals. `times` is sorted.
pub fn long_gap(times: &[u64], max_gap_ns: u64, max_periods: u32) -> Option<Gap> {
    let mut intervals: Vec<u64> = times
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .filter(|&d| d > 0)
        .collect();
    if intervals.is_empty() {
        return None;
    }
    intervals.sort_unstable();
    let median = intervals[intervals.len() / 2];
    let relative = median.saturating_mul(u64::from(max_periods));
    times.windows(2).enumerate().find_map(|(i, w)| {
        let gap = w[1].saturating_sub(w[0]);
        let limit = if gap > max_gap_ns {
            GapLimit::Absolute
        } else if gap > relative {
            GapLimit::Periods
        } else {
            return None;
        };
        Some(Gap {
            index: i,
            from_ns: w[0],
            to_ns: w[1],
            median_ns: median,
            limit,
        })
    })
}

/// A gap [`long_gap`] found: between sample `index` and the next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gap {
    /// Index of the sample before the gap.
    pub index: usize,
    /// Time of the sample before the gap.
    pub from_ns: u64,
    /// Time of the sample after it.
    pub to_ns: u64,
    /// The topic's median interval.
    pub median_ns: u64,
    /// Which bound it exceeds.
    pub limit: GapLimit,
}

/// The bound a gap exceeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GapLimit {
    /// `max_gap_ns`.
    Absolute,
    /// `max_gap_periods` times the median interval.
    Periods,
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
        assert_eq!(grid(100, 400, 100, 10), Some(vec![100, 200, 300, 400]));
        assert_eq!(grid(100, 399, 100, 10), Some(vec![100, 200, 300]));
        assert_eq!(grid(5, 4, 1, 10), Some(vec![]));
    }

    #[test]
    fn a_grid_over_its_limit_is_not_built() {
        // The clock jump of the issue: 1970 to now at 30 Hz would be 5.7e10 points.
        let now = 1_700_000_000_000_000_000;
        assert_eq!(grid_len(0, now, 33_333_333), now / 33_333_333 + 1);
        assert_eq!(grid(0, now, 33_333_333, 216_000), None);
        assert_eq!(grid(0, 300, 100, 4).map(|g| g.len()), Some(4));
        assert_eq!(grid(0, 300, 100, 3), None);
        assert_eq!(grid_len(0, u64::MAX, 1), u64::MAX);
    }

    #[test]
    fn gaps_over_a_second_or_ten_median_periods_are_found() {
        let every_10ms: Vec<u64> = (0..50).map(|k| k * 10).collect();
        assert_eq!(long_gap(&every_10ms, 1000, 10), None);
        // One 150 ms hole in a 10 ms topic: under a second, over ten periods.
        let mut holed = every_10ms.clone();
        for t in holed.iter_mut().skip(20) {
            *t += 140;
        }
        let gap = long_gap(&holed, 1000, 10).unwrap();
        assert_eq!((gap.index, gap.from_ns, gap.to_ns), (19, 190, 340));
        assert_eq!((gap.median_ns, gap.limit), (10, GapLimit::Periods));
        // Exactly ten periods passes.
        let mut ten = every_10ms.clone();
        for t in ten.iter_mut().skip(20) {
            *t += 90;
        }
        assert_eq!(long_gap(&ten, 1000, 10), None);
        // The clock jump: the first sample at 1970, the rest now.
        let jump = [0, 1_700_000_000_000_000_000, 1_700_000_000_010_000_000];
        assert_eq!(long_gap(&jump, 1000, 10).unwrap().limit, GapLimit::Absolute);
        // Forty samples over an hour: every gap is 90 s.
        let sparse: Vec<u64> = (0..40).map(|k| k * 90_000_000_000).collect();
        let gap = long_gap(&sparse, 1_000_000_000, 10).unwrap();
        assert_eq!((gap.index, gap.limit), (0, GapLimit::Absolute));
        // Repeated stamps do not make the median zero; one or two samples have no median gap.
        assert_eq!(long_gap(&[0, 0, 0, 10, 20], 1000, 10), None);
        assert_eq!(long_gap(&[5], 1000, 10), None);
        assert_eq!(long_gap(&[5, 5], 1000, 10), None);
        assert_eq!(long_gap(&[0, 500], 1000, 10), None);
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
