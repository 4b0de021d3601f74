//! Matrices of offline action errors (lower is better): values, metrics' signs, CSV.
#![allow(clippy::unwrap_used)]

use stellar_report::{ClMetrics, Measure, SuccessMatrix, parse_csv, to_csv};

fn errors(rows: &[&[f64]]) -> SuccessMatrix {
    let m = rows.len();
    let tasks = (1..=m).map(|j| format!("t{j}")).collect();
    let rows = rows
        .iter()
        .map(|r| (0..m).map(|j| r.get(j).copied()).collect())
        .collect();
    SuccessMatrix::with_measure(tasks, rows, Measure::ActionError, "test").unwrap()
}

#[test]
fn forgetting_is_a_rise_of_error_and_nbt_stays_positive_for_it() {
    // Task 1's error rises from 0.2 to 0.5 after task 2: forgetting of 0.3.
    let r = errors(&[&[0.2], &[0.5, 0.1]]);
    let m = ClMetrics::from_matrix(&r);
    assert!((m.nbt - 0.15).abs() < 1e-12, "{m:?}"); // (0.3 + 0) / 2
    assert!((m.fwt - 0.15).abs() < 1e-12, "{m:?}"); // (0.2 + 0.1) / 2
    assert!((m.final_sr - 0.3).abs() < 1e-12, "{m:?}"); // (0.5 + 0.1) / 2
    // Task 1 improving (error falling) is negative NBT, as for success rising.
    let better = ClMetrics::from_matrix(&errors(&[&[0.5], &[0.2, 0.1]]));
    assert!((better.nbt + 0.15).abs() < 1e-12, "{better:?}");
    // The same numbers read as success rates have the opposite NBT.
    let as_success = ClMetrics::from_matrix(
        &SuccessMatrix::from_rows(&[vec![0.2, 0.0], vec![0.5, 0.1]]).unwrap(),
    );
    assert!((as_success.nbt + 0.15).abs() < 1e-12, "{as_success:?}");
}

#[test]
fn errors_above_one_are_fine_but_negative_or_nan_ones_are_refused() {
    let r = errors(&[&[3.5]]);
    assert_eq!(r.get(0, 0), Some(3.5));
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let err = SuccessMatrix::with_measure(
            vec!["t1".into()],
            vec![vec![Some(bad)]],
            Measure::ActionError,
            "R.csv",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("R.csv") && err.contains("action_error"),
            "{err}"
        );
    }
    // 3.5 is not a success rate.
    assert!(SuccessMatrix::from_rows(&[vec![3.5]]).is_err());
}

#[test]
fn the_measure_survives_a_csv_round_trip() {
    let r = errors(&[&[0.25], &[0.5, 1.75]]);
    let text = to_csv(&r);
    assert!(text.starts_with("# measure: action_error\n"), "{text}");
    let back = parse_csv(&text, "R.csv").unwrap();
    assert_eq!(back, r);
    assert_eq!(back.measure(), Measure::ActionError);
    // A success matrix's CSV has no measure line and reads back as success.
    let s = SuccessMatrix::from_rows(&[vec![0.5]]).unwrap();
    assert!(!to_csv(&s).contains("measure"));
    assert_eq!(
        parse_csv(&to_csv(&s), "x").unwrap().measure(),
        Measure::SuccessRate
    );
    let err = parse_csv("# measure: speed\nstage,a\n1,0.5\n", "R.csv")
        .unwrap_err()
        .to_string();
    assert!(err.contains("R.csv") && err.contains("speed"), "{err}");
}

/// A summary of one seed's action-error matrix, with its bootstrap intervals.
fn error_summary() -> stellar_report::MetricSummary {
    let r = errors(&[&[1.2], &[1.6, 0.9]]);
    let mut s = stellar_report::MetricSummary::over_seeds(&[ClMetrics::from_matrix(&r)]).unwrap();
    assert_eq!(s.mean.measure, Measure::ActionError);
    let samples = stellar_report::RunSamples {
        measure: Measure::ActionError,
        tasks: vec!["t1".into(), "t2".into()],
        samples: vec![
            vec![vec![1.1, 1.3], vec![]],
            vec![vec![1.5, 1.7], vec![0.8, 1.0]],
        ],
        joint: false,
    };
    s.ci = Some(stellar_report::bootstrap_metrics(&[samples], 200, 0).unwrap());
    s
}

#[test]
fn offline_metrics_are_named_as_errors_with_arrows_down_in_their_own_unit() {
    let mut s = error_summary();
    let ci = s.ci.take().unwrap();
    let md = stellar_report::metrics_markdown(&[("ER".into(), s)]);
    assert!(
        md.starts_with(
            "| method | seeds | Error when learned (↓) | Forgetting: error rise (↓) | Mean error (↓) | Final error (↓) |"
        ),
        "{md}"
    );
    assert!(!md.contains('↑') && !md.contains("SR"), "{md}");
    // Error when learned 1.05, rise 0.2, curve mean 1.15, final 1.25: not multiplied by 100.
    assert!(
        md.contains("| ER | 1 | 1.050 | 0.200 | 1.150 | 1.250 |"),
        "{md}"
    );
    // With intervals: the same unit.
    s.ci = Some(ci);
    let md = stellar_report::metrics_markdown(&[("ER".into(), s)]);
    assert!(md.contains("| ER | 1 | 1.050 ["), "{md}");
    assert!(!md.contains("105.0") && !md.contains("125.0"), "{md}");
    let csv = stellar_report::metrics_csv(&[("ER".into(), s)]);
    assert!(
        csv.starts_with(
            "# measure: action_error\nmethod,seeds,error_when_learned,error_when_learned_std,error_rise,error_rise_std,mean_error,mean_error_std,final_error,final_error_std\nER,1,"
        ),
        "{csv}"
    );
    assert!(csv.trim_end().ends_with(",1.25,0"), "{csv}");
    // Paired differences of errors: named as errors, in their unit.
    let d = stellar_report::compare(
        &[stellar_report::RunSamples {
            measure: Measure::ActionError,
            tasks: vec!["t1".into()],
            samples: vec![vec![vec![1.5, 1.5]]],
            joint: false,
        }],
        &[stellar_report::RunSamples {
            measure: Measure::ActionError,
            tasks: vec!["t1".into()],
            samples: vec![vec![vec![1.0, 1.0]]],
            joint: false,
        }],
        50,
        0,
    )
    .unwrap();
    let diff = stellar_report::differences_markdown(&[("A".into(), "B".into(), d)]);
    assert!(
        diff.starts_with(
            "| a - b | seeds | Error when learned (t) | Error rise (t) | Mean error (t) | \
             Final error (t) | Error when learned (bootstrap) |"
        ),
        "{diff}"
    );
    // One seed: no t interval, the bootstrap's in the error's unit.
    assert!(d.seed_t.is_none());
    assert!(
        diff.contains("| n/a |") && diff.contains("0.500 [0.500, 0.500]"),
        "{diff}"
    );
}

#[test]
fn success_metrics_keep_the_papers_names_in_percent() {
    let r = SuccessMatrix::from_rows(&[vec![0.5, 0.0], vec![0.3, 1.0]]).unwrap();
    let s = stellar_report::MetricSummary::over_seeds(&[ClMetrics::from_matrix(&r)]).unwrap();
    let md = stellar_report::metrics_markdown(&[("ER".into(), s)]);
    assert!(
        md.starts_with("| method | seeds | FWT (↑) | NBT (↓) | AUC (↑) | Final SR (↑) |"),
        "{md}"
    );
    assert!(
        md.contains("| ER | 1 | 75.0 | 10.0 | 70.0 | 65.0 |"),
        "{md}"
    );
    let csv = stellar_report::metrics_csv(&[("ER".into(), s)]);
    assert!(
        csv.starts_with("method,seeds,fwt,fwt_std,nbt,nbt_std,auc,auc_std,final_sr,final_sr_std\n"),
        "{csv}"
    );
}

#[test]
fn the_metrics_plot_of_errors_draws() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metrics.png");
    stellar_report::plot_metric_bars(&[("ER".into(), error_summary())], "offline", &path).unwrap();
    assert!(std::fs::metadata(&path).unwrap().len() > 1000);
}
