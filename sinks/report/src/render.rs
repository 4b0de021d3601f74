//! Human-readable renderings: the metrics table in markdown and CSV, the matrix in markdown.

use crate::bootstrap::{Interval, MetricIntervals};
use crate::matrix::SuccessMatrix;
use crate::metrics::MetricSummary;

fn pct(mean: f64, std: f64, seeds: usize) -> String {
    // NaN is a metric the protocol does not define (FWT / NBT of the multitask bound).
    if mean.is_nan() {
        "n/a".into()
    } else if seeds > 1 {
        format!("{:.1} ± {:.1}", 100.0 * mean, 100.0 * std)
    } else {
        format!("{:.1}", 100.0 * mean)
    }
}

/// An interval in percent: `mean [lo, hi]`.
fn pct_ci(i: &Interval) -> String {
    if i.mean.is_nan() {
        "n/a".into()
    } else {
        format!(
            "{:.1} [{:.1}, {:.1}]",
            100.0 * i.mean,
            100.0 * i.lo,
            100.0 * i.hi
        )
    }
}

/// A markdown table with one row per method (in percent, `mean ± std` over seeds, and where
/// the per-episode values are known `mean [95% interval]`, bootstrapped over seeds and
/// episodes; `n/a` where a metric is undefined, as FWT and NBT are for the multitask bound).
pub fn metrics_markdown(rows: &[(String, MetricSummary)]) -> String {
    let with_ci = rows.iter().any(|(_, s)| s.ci.is_some());
    let mut out = String::from(
        "| method | seeds | FWT (↑) | NBT (↓) | AUC (↑) | Final SR (↑) |\n|---|---|---|---|---|---|\n",
    );
    for (name, s) in rows {
        let cells: Vec<String> = match &s.ci {
            Some(ci) => ci.as_array().iter().map(pct_ci).collect(),
            None => s
                .mean
                .as_array()
                .into_iter()
                .zip(s.std.as_array())
                .map(|(m, d)| pct(m, d, s.seeds))
                .collect(),
        };
        out.push_str(&format!(
            "| {name} | {} | {} |\n",
            s.seeds,
            cells.join(" | ")
        ));
    }
    if with_ci {
        out.push_str(
            "\nIn brackets: 95% intervals, percentile bootstrap over seeds and over the episodes \
             behind every cell of R.\n",
        );
    }
    out
}

/// Paired differences `a - b` of methods evaluated on the same seeds and episodes, in
/// percent with their 95% intervals; `holds` where the interval excludes 0.
pub fn differences_markdown(rows: &[(String, String, MetricIntervals)]) -> String {
    let mut out =
        String::from("| a - b | seeds | FWT | NBT | AUC | Final SR |\n|---|---|---|---|---|---|\n");
    for (a, b, d) in rows {
        let cells: Vec<String> = d
            .as_array()
            .iter()
            .map(|i| {
                let mark = match i.sign() {
                    std::cmp::Ordering::Equal => "",
                    _ => " *",
                };
                format!("{}{mark}", pct_ci(i))
            })
            .collect();
        out.push_str(&format!(
            "| {a} - {b} | {} | {} |\n",
            d.seeds,
            cells.join(" | ")
        ));
    }
    out.push_str(
        "\n`*`: the 95% interval of the paired difference excludes 0 (same seeds and evaluation \
         episodes for both methods; percentile bootstrap).\n",
    );
    out
}

/// The same table as CSV, rates in `[0, 1]` with separate std columns; an undefined metric
/// (FWT and NBT of the multitask bound) is an empty cell.
pub fn metrics_csv(rows: &[(String, MetricSummary)]) -> String {
    let num = |v: f64| {
        if v.is_nan() {
            String::new()
        } else {
            v.to_string()
        }
    };
    // A metric that does not apply (n/a) has no spread either.
    let spread = |mean: f64, std: f64| {
        if mean.is_nan() {
            String::new()
        } else {
            num(std)
        }
    };
    let mut out =
        String::from("method,seeds,fwt,fwt_std,nbt,nbt_std,auc,auc_std,final_sr,final_sr_std\n");
    for (name, s) in rows {
        out.push_str(&format!(
            "{name},{},{},{},{},{},{},{},{},{}\n",
            s.seeds,
            num(s.mean.fwt),
            spread(s.mean.fwt, s.std.fwt),
            num(s.mean.nbt),
            spread(s.mean.nbt, s.std.nbt),
            num(s.mean.auc),
            spread(s.mean.auc, s.std.auc),
            num(s.mean.final_sr),
            spread(s.mean.final_sr, s.std.final_sr)
        ));
    }
    out
}

/// The success matrix as a markdown table in percent (an action-error matrix: errors, said so
/// above the table); unevaluated cells show `·`; the one row of a joint (multitask) matrix is
/// labelled `all (joint)`.
pub fn matrix_markdown(r: &SuccessMatrix) -> String {
    let mut out = String::new();
    if !r.measure().higher_is_better() {
        out.push_str(&format!("Cells: {}.\n\n", r.measure().label()));
    }
    out.push_str("| after task |");
    for t in r.tasks() {
        out.push_str(&format!(" {t} |"));
    }
    out.push_str("\n|---|");
    out.push_str(&"---|".repeat(r.tasks().len()));
    out.push('\n');
    for (i, row) in r.rows().iter().enumerate() {
        if r.is_joint() {
            out.push_str("| all (joint) |");
        } else {
            out.push_str(&format!("| {} |", i + 1));
        }
        for cell in row {
            match cell {
                Some(v) if r.measure().higher_is_better() => {
                    out.push_str(&format!(" {:.0} |", 100.0 * v));
                }
                Some(v) => out.push_str(&format!(" {v:.3} |")),
                None => out.push_str(" · |"),
            }
        }
        out.push('\n');
    }
    out
}
