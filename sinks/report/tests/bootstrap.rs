//! Bootstrapped intervals of the metrics against analytic values, and paired comparisons.
#![allow(clippy::unwrap_used)]

use stellar_report::{Measure, RunSamples, bootstrap_metrics, paired_difference};

/// A one-task run whose only cell holds `samples`.
fn one_cell(samples: Vec<f64>) -> RunSamples {
    RunSamples {
        measure: Measure::SuccessRate,
        tasks: vec!["t1".into()],
        samples: vec![vec![samples]],
        joint: false,
    }
}

/// `n` rollouts, the first `wins` successful.
fn bernoulli(n: usize, wins: usize) -> Vec<f64> {
    (0..n).map(|i| if i < wins { 1.0 } else { 0.0 }).collect()
}

#[test]
fn the_interval_of_one_rate_matches_the_normal_approximation() {
    // 400 rollouts, 200 successes: the mean's standard error is sqrt(0.25 / 400) = 0.025, so
    // the 95% interval is 0.5 +- 1.96 * 0.025 = [0.451, 0.549].
    let r = bootstrap_metrics(&[one_cell(bernoulli(400, 200))], 4000, 7).unwrap();
    assert_eq!(r.final_sr.mean, 0.5);
    let half = 1.959_964 * 0.025;
    assert!(
        (r.final_sr.lo - (0.5 - half)).abs() < 0.006,
        "{:?}",
        r.final_sr
    );
    assert!(
        (r.final_sr.hi - (0.5 + half)).abs() < 0.006,
        "{:?}",
        r.final_sr
    );
    // FWT of a one-task run is the same cell.
    assert_eq!(r.fwt, r.final_sr);
    // No variation, no width.
    let sure = bootstrap_metrics(&[one_cell(bernoulli(20, 20))], 500, 1).unwrap();
    assert_eq!((sure.final_sr.lo, sure.final_sr.hi), (1.0, 1.0));
    // The same seed draws the same interval; another seed a slightly different one.
    let again = bootstrap_metrics(&[one_cell(bernoulli(400, 200))], 4000, 7).unwrap();
    assert_eq!(again, r);
}

#[test]
fn seeds_are_resampled_too() {
    // Two seeds with no episode noise (every rollout the same) but different rates: the
    // spread comes from the seeds alone. Drawing 2 of {0.2, 0.8} with replacement gives means
    // 0.2, 0.5 or 0.8 (probabilities 1/4, 1/2, 1/4): the interval spans [0.2, 0.8].
    let runs = [one_cell(bernoulli(10, 2)), one_cell(bernoulli(10, 8))];
    let runs = runs.map(|mut r| {
        let v = r.samples[0][0].iter().sum::<f64>() / 10.0;
        r.samples[0][0] = vec![v; 10];
        r
    });
    let r = bootstrap_metrics(&runs, 4000, 3).unwrap();
    assert!((r.final_sr.mean - 0.5).abs() < 1e-12);
    assert!(
        (r.final_sr.lo - 0.2).abs() < 1e-12 && (r.final_sr.hi - 0.8).abs() < 1e-12,
        "{r:?}"
    );
}

#[test]
fn a_paired_comparison_cancels_what_both_methods_share() {
    // Method a succeeds on every episode b succeeds on, plus 10 more of 100 (the same
    // evaluation seeds): paired, the difference's interval is far narrower than the two
    // rates' own intervals.
    let b = one_cell(bernoulli(100, 40));
    let a = one_cell(bernoulli(100, 50));
    let d =
        paired_difference(std::slice::from_ref(&a), std::slice::from_ref(&b), 4000, 11).unwrap();
    assert!((d.final_sr.mean - 0.1).abs() < 1e-12);
    assert!(d.final_sr.lo > 0.0, "a beats b: {:?}", d.final_sr);
    let (ia, ib) = (
        bootstrap_metrics(std::slice::from_ref(&a), 4000, 11)
            .unwrap()
            .final_sr,
        bootstrap_metrics(&[b], 4000, 11).unwrap().final_sr,
    );
    // Unpaired, the two intervals overlap; paired, the difference is clearly positive.
    assert!(ia.lo < ib.hi, "{ia:?} {ib:?}");
    // The paired difference of the sample is a binomial count of the 10 extra wins: its
    // standard error is sqrt(0.1 * 0.9 / 100) = 0.03, 95% half-width 0.059.
    assert!(
        ((d.final_sr.hi - d.final_sr.lo) / 2.0 - 0.0588).abs() < 0.008,
        "{d:?}"
    );
    // A method against itself differs by exactly nothing.
    let same =
        paired_difference(std::slice::from_ref(&a), std::slice::from_ref(&a), 500, 2).unwrap();
    assert_eq!((same.final_sr.lo, same.final_sr.hi), (0.0, 0.0));
    // Runs that were not evaluated on the same episodes do not pair.
    let short = one_cell(bernoulli(99, 40));
    let err = paired_difference(&[a], &[short], 10, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("same tasks and episodes"), "{err}");
}

#[test]
fn nbt_intervals_follow_forgetting_and_samples_round_trip() {
    // Task 1 at 100% right after learning it, at 50% after task 2 (of 20 rollouts each).
    let run = RunSamples {
        measure: Measure::SuccessRate,
        tasks: vec!["t1".into(), "t2".into()],
        samples: vec![
            vec![bernoulli(20, 20), vec![]],
            vec![bernoulli(20, 10), bernoulli(20, 20)],
        ],
        joint: false,
    };
    let r = bootstrap_metrics(std::slice::from_ref(&run), 2000, 5).unwrap();
    // NBT = (1 - 0.5) / 2 = 0.25, its interval inside (0, 0.5).
    assert!((r.nbt.mean - 0.25).abs() < 1e-12, "{r:?}");
    assert!(r.nbt.lo > 0.05 && r.nbt.hi < 0.45, "{r:?}");
    assert_eq!(run.matrix().unwrap().get(1, 0), Some(0.5));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("R.samples.json");
    run.write(&path).unwrap();
    assert_eq!(RunSamples::read(&path).unwrap(), run);
    std::fs::write(&path, "{").unwrap();
    let err = RunSamples::read(&path).unwrap_err().to_string();
    assert!(err.contains("R.samples.json"), "{err}");
}
