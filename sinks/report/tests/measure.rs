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
