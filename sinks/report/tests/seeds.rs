//! Student-t intervals over seeds against analytic cases and scipy's values
//! (`scipy.stats.t.ppf` / `.cdf`, scipy 1.16, printed with `repr`).

use stellar_report::{
    ClMetrics, Measure, MetricSummary, SuccessMatrix, metrics_markdown, paired_seed_intervals,
    student_t_cdf, student_t_quantile, t_interval,
};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1.0)
}

#[test]
fn quantiles_match_analytic_forms_and_scipy() {
    // df = 1 is Cauchy: tan(pi (p - 1/2)); df = 2 has (2p - 1) / sqrt(2 p (1 - p)).
    let p: f64 = 0.975;
    let cauchy = (std::f64::consts::PI * (p - 0.5)).tan();
    let df2 = (2.0 * p - 1.0) / (2.0 * p * (1.0 - p)).sqrt();
    assert!(close(student_t_quantile(p, 1.0), cauchy, 1e-10));
    assert!(close(student_t_quantile(p, 2.0), df2, 1e-10));
    for (df, scipy) in [
        (1.0, 12.706204736174694),
        (2.0, 4.302652729749462),
        (3.0, 3.1824463052837078),
        (4.0, 2.7764451051977934),
        (9.0, 2.262157162798205),
        (29.0, 2.045229642132703),
        (100.0, 1.9839715185235518),
    ] {
        let q = student_t_quantile(0.975, df);
        assert!(
            close(q, scipy, 1e-9),
            "df {df}: {q} against scipy's {scipy}"
        );
        assert!(close(student_t_quantile(0.025, df), -scipy, 1e-9));
    }
    assert_eq!(student_t_quantile(0.5, 3.0), 0.0);
}

#[test]
fn cdf_matches_scipy_and_is_symmetric() {
    assert!(close(student_t_cdf(1.5, 3.0), 0.8847080673775886, 1e-12));
    assert!(close(student_t_cdf(-0.7, 7.5), 0.2525278109369252, 1e-12));
    // Cauchy's CDF.
    for t in [-3.0, -0.2, 0.0, 0.9, 40.0] {
        let cauchy = 0.5 + f64::atan(t) / std::f64::consts::PI;
        assert!(close(student_t_cdf(t, 1.0), cauchy, 1e-12), "t = {t}");
        assert!(close(
            student_t_cdf(t, 5.0) + student_t_cdf(-t, 5.0),
            1.0,
            1e-14
        ));
    }
}

#[test]
fn the_issue_example_interval_over_three_seeds() {
    // T-Stellar - ER Final SR per seed on CW10 (issue 21): +0.5, +5.0, -8.5 points.
    let i = t_interval(&[0.5, 5.0, -8.5]).unwrap();
    assert!(close(i.mean, -1.0, 1e-12));
    assert!(close(i.lo, -18.075623651185417, 1e-10), "{}", i.lo);
    assert!(close(i.hi, 16.075623651185417, 1e-10), "{}", i.hi);
    // One seed says nothing of the spread between seeds; NaN is a metric that does not apply.
    assert!(t_interval(&[3.0]).is_none());
    assert!(t_interval(&[1.0, f64::NAN]).is_none());
}

fn run(final_sr: f64, fwt: f64) -> ClMetrics {
    ClMetrics::from_array([fwt, 0.1, 0.5, final_sr], Measure::SuccessRate)
}

#[test]
fn paired_interval_is_the_t_interval_of_the_differences() {
    let a = [run(0.70, 0.9), run(0.75, 0.8), run(0.60, 0.85)];
    let b = [run(0.695, 0.9), run(0.70, 0.8), run(0.685, 0.85)];
    let d = paired_seed_intervals(&a, &b).unwrap();
    let direct = t_interval(&[0.005, 0.05, -0.085]).unwrap();
    assert!(close(d.final_sr.lo, direct.lo, 1e-12) && close(d.final_sr.hi, direct.hi, 1e-12));
    // Equal FWT on every seed: a zero-width interval at 0.
    assert_eq!((d.fwt.lo, d.fwt.hi), (0.0, 0.0));
    assert!(paired_seed_intervals(&a, &b[..2]).is_none());
}

#[test]
fn the_metrics_table_leads_with_t_intervals_and_counts_seeds() {
    let seeds: Vec<ClMetrics> = [0.6, 0.7, 0.8]
        .iter()
        .map(|&f| {
            let r = SuccessMatrix::from_rows(&[vec![1.0, 0.0], vec![f, 1.0]]).unwrap();
            ClMetrics::from_matrix(&r)
        })
        .collect();
    let s = MetricSummary::over_seeds(&seeds).unwrap();
    let t = s.seed_t.expect("three seeds give a t interval");
    assert_eq!(t.seeds, 3);
    // Final SR per seed: 0.8, 0.85, 0.9, so mean 85.0 and half-width t(2) * 0.05 / sqrt(3).
    let half = 100.0 * 4.302652729749462 * 0.05 / 3f64.sqrt();
    let md = metrics_markdown(&[("T".into(), s)]);
    let expected = format!("85.0 [{:.1}, {:.1}]", 85.0 - half, 85.0 + half);
    assert!(md.contains(&expected), "{md}");
    assert!(md.contains("Student-t"), "{md}");
    let one = MetricSummary::over_seeds(&seeds[..1]).unwrap();
    assert!(one.seed_t.is_none());
    assert!(!metrics_markdown(&[("T".into(), one)]).contains('['));
}
