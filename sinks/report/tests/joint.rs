//! The multitask upper bound's joint matrix: one row evaluating every task; FWT and NBT are
//! undefined (n/a), AUC = Final SR = the row's mean; it survives CSV and renders honestly.

#![allow(clippy::unwrap_used)]

use stellar_report::{
    ClMetrics, MetricSummary, SuccessMatrix, matrix_markdown, metrics_csv, metrics_markdown,
    parse_csv, to_csv,
};

fn names() -> Vec<String> {
    vec!["hammer".into(), "push".into(), "faucet".into()]
}

#[test]
fn joint_metrics_are_final_sr_only() {
    let r = SuccessMatrix::joint(names(), vec![0.2, 0.5, 0.8], "t").unwrap();
    assert!(r.is_joint());
    assert_eq!(r.stages(), 1);
    let m = ClMetrics::from_matrix(&r);
    assert!(m.fwt.is_nan() && m.nbt.is_nan(), "{m:?}");
    assert!((m.final_sr - 0.5).abs() < 1e-12 && (m.auc - 0.5).abs() < 1e-12);
    // The same numbers as a one-row continual matrix would say FWT = R[0][0] = 0.2: the flag
    // is what makes it a joint evaluation.
    let partial =
        SuccessMatrix::new(names(), vec![vec![Some(0.2), Some(0.5), Some(0.8)]], "t").unwrap();
    assert!(!partial.is_joint());
    assert_eq!(ClMetrics::from_matrix(&partial).fwt, 0.2);
}

#[test]
fn joint_rows_must_cover_every_task() {
    assert!(SuccessMatrix::joint(names(), vec![0.2, 0.5], "t").is_err());
    assert!(SuccessMatrix::joint(names(), vec![0.2, 0.5, 1.5], "t").is_err());
    let err = parse_csv("stage,a,b\nall,0.5,\n", "f.csv")
        .unwrap_err()
        .to_string();
    assert!(err.contains("f.csv") && err.contains("every task"), "{err}");
}

#[test]
fn joint_matrix_round_trips_through_csv() {
    let r = SuccessMatrix::joint(names(), vec![0.25, 0.5, 1.0], "t").unwrap();
    let text = to_csv(&r);
    assert_eq!(text, "stage,hammer,push,faucet\nall,0.25,0.5,1\n");
    let back = parse_csv(&text, "t").unwrap();
    assert!(back.is_joint());
    assert_eq!(back, r);
    assert_eq!(
        ClMetrics::from_matrix(&back).final_sr,
        ClMetrics::from_matrix(&r).final_sr
    );
    assert!(matrix_markdown(&r).contains("| all (joint) | 25 | 50 | 100 |"));
}

#[test]
fn renderings_show_undefined_metrics_as_na() {
    let seeds: Vec<ClMetrics> = [vec![0.2, 0.4, 0.6], vec![0.4, 0.6, 0.8]]
        .into_iter()
        .map(|row| ClMetrics::from_matrix(&SuccessMatrix::joint(names(), row, "t").unwrap()))
        .collect();
    let s = MetricSummary::over_seeds(&seeds).unwrap();
    assert!((s.mean.final_sr - 0.5).abs() < 1e-12);
    assert!((s.std.final_sr - 0.02f64.sqrt()).abs() < 1e-12);
    let md = metrics_markdown(&[("Multitask".into(), s)]);
    assert!(
        // Two seeds: the t interval 50 ± t(0.975, 1) * 14.1 / sqrt(2) = 50 ± 12.706 * 10.
        md.contains("| Multitask | 2 | n/a | n/a | 50.0 [-77.1, 177.1] | 50.0 [-77.1, 177.1] |"),
        "{md}"
    );
    let csv = metrics_csv(&[("Multitask".into(), s)]);
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(&row[..6], ["Multitask", "2", "", "", "", ""]);
    assert_eq!(row[8].parse::<f64>().unwrap(), s.mean.final_sr);
}
