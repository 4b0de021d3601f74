//! Metrics against matrices computed by hand from the paper's formulas.

#![allow(clippy::unwrap_used)]

use stellar_report::{ClMetrics, MetricSummary, SuccessMatrix, parse_csv};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

/// R = [[.8], [.6, .9], [.4, .7, 1.]]:
/// FWT = (.8 + .9 + 1) / 3 = .9;
/// NBT = ((.2 + .4) / 2 + .2 / 1 + 0) / 3 = 1/6;
/// AUC = ((.8 + .6 + .4) / 3 + (.9 + .7) / 2 + 1) / 3 = .8;
/// Final SR = (.4 + .7 + 1) / 3 = .7.
#[test]
fn three_tasks_by_hand() {
    let r = parse_csv("0.8,,\n0.6,0.9,\n0.4,0.7,1.0\n", "hand").unwrap();
    let m = ClMetrics::from_matrix(&r);
    assert!(close(m.fwt, 0.9), "{m:?}");
    assert!(close(m.nbt, 1.0 / 6.0), "{m:?}");
    assert!(close(m.auc, 0.8), "{m:?}");
    assert!(close(m.final_sr, 0.7), "{m:?}");
}

/// Upper-triangle values (zero-shot success on future tasks) must not change any metric.
#[test]
fn future_tasks_do_not_count() {
    let a = SuccessMatrix::from_rows(&[
        vec![0.8, 0.0, 0.0],
        vec![0.6, 0.9, 0.0],
        vec![0.4, 0.7, 1.0],
    ])
    .unwrap();
    let b = SuccessMatrix::from_rows(&[
        vec![0.8, 0.5, 0.3],
        vec![0.6, 0.9, 0.9],
        vec![0.4, 0.7, 1.0],
    ])
    .unwrap();
    assert_eq!(ClMetrics::from_matrix(&a), ClMetrics::from_matrix(&b));
}

/// One task: NBT's only term is the m = M term, counted as 0; the rest is R[1,1].
#[test]
fn single_task() {
    let m = ClMetrics::from_matrix(&SuccessMatrix::from_rows(&[vec![0.35]]).unwrap());
    assert!(close(m.fwt, 0.35) && close(m.auc, 0.35) && close(m.final_sr, 0.35));
    assert_eq!(m.nbt, 0.0);
}

/// No forgetting: NBT 0 and AUC = FWT = Final SR.
#[test]
fn perfect_retention() {
    let r = SuccessMatrix::from_rows(&[vec![1.0, 0.0], vec![1.0, 1.0]]).unwrap();
    let m = ClMetrics::from_matrix(&r);
    assert_eq!((m.fwt, m.nbt, m.auc, m.final_sr), (1.0, 0.0, 1.0, 1.0));
}

/// Catastrophic forgetting of 4 tasks: every old task drops from 1 to 0 at the next stage.
/// NBT = (1 + 1 + 1 + 0) / 4 = .75; AUC = (1/4 + 1/3 + 1/2 + 1) / 4; Final SR = 1/4.
#[test]
fn catastrophic_forgetting() {
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|i| (0..4).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect();
    let m = ClMetrics::from_matrix(&SuccessMatrix::from_rows(&rows).unwrap());
    assert!(close(m.fwt, 1.0));
    assert!(close(m.nbt, 0.75));
    assert!(close(m.auc, (0.25 + 1.0 / 3.0 + 0.5 + 1.0) / 4.0));
    assert!(close(m.final_sr, 0.25));
}

/// Backward transfer that helps (later learning improves an old task) gives a negative NBT.
#[test]
fn positive_backward_transfer_is_negative_nbt() {
    let r = SuccessMatrix::from_rows(&[vec![0.2, 0.0], vec![0.6, 0.5]]).unwrap();
    let m = ClMetrics::from_matrix(&r);
    assert!(close(m.nbt, (0.2 - 0.6) / 2.0));
    assert!(close(m.auc, ((0.2 + 0.6) / 2.0 + 0.5) / 2.0));
}

/// A run in progress (2 of 3 tasks learned): metrics over the 2 learned tasks.
#[test]
fn run_in_progress() {
    let r = parse_csv("stage,a,b,c\n1,0.8,,\n2,0.6,0.9,\n", "partial").unwrap();
    assert_eq!(r.stages(), 2);
    let m = ClMetrics::from_matrix(&r);
    assert!(close(m.fwt, 0.85));
    assert!(close(m.nbt, 0.1));
    assert!(close(m.final_sr, 0.75));
}

/// Seeds: mean and sample standard deviation (n - 1).
#[test]
fn seeds_mean_and_sample_std() {
    let a = ClMetrics::from_matrix(&SuccessMatrix::from_rows(&[vec![0.2]]).unwrap());
    let b = ClMetrics::from_matrix(&SuccessMatrix::from_rows(&[vec![0.4]]).unwrap());
    let c = ClMetrics::from_matrix(&SuccessMatrix::from_rows(&[vec![0.9]]).unwrap());
    let s = MetricSummary::over_seeds(&[a, b, c]).unwrap();
    assert!(close(s.mean.fwt, 0.5));
    // deviations -.3, -.1, .4 -> (0.09 + 0.01 + 0.16) / 2 = 0.13
    assert!(close(s.std.fwt, 0.13f64.sqrt()));
    assert_eq!(s.seeds, 3);
    let one = MetricSummary::over_seeds(&[a]).unwrap();
    assert_eq!(one.std.fwt, 0.0);
    assert!(MetricSummary::over_seeds(&[]).is_none());
}
