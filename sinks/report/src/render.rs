//! Human-readable renderings: the metrics table in markdown and CSV, the matrix in markdown.

use crate::matrix::SuccessMatrix;
use crate::metrics::MetricSummary;

fn pct(mean: f64, std: f64, seeds: usize) -> String {
    if seeds > 1 {
        format!("{:.1} ± {:.1}", 100.0 * mean, 100.0 * std)
    } else {
        format!("{:.1}", 100.0 * mean)
    }
}

/// A markdown table with one row per method (in percent, `mean ± std` over seeds).
pub fn metrics_markdown(rows: &[(String, MetricSummary)]) -> String {
    let mut out = String::from(
        "| method | seeds | FWT (↑) | NBT (↓) | AUC (↑) | Final SR (↑) |\n|---|---|---|---|---|---|\n",
    );
    for (name, s) in rows {
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} |\n",
            s.seeds,
            pct(s.mean.fwt, s.std.fwt, s.seeds),
            pct(s.mean.nbt, s.std.nbt, s.seeds),
            pct(s.mean.auc, s.std.auc, s.seeds),
            pct(s.mean.final_sr, s.std.final_sr, s.seeds),
        ));
    }
    out
}

/// The same table as CSV, rates in `[0, 1]` with separate std columns.
pub fn metrics_csv(rows: &[(String, MetricSummary)]) -> String {
    let mut out =
        String::from("method,seeds,fwt,fwt_std,nbt,nbt_std,auc,auc_std,final_sr,final_sr_std\n");
    for (name, s) in rows {
        out.push_str(&format!(
            "{name},{},{},{},{},{},{},{},{},{}\n",
            s.seeds,
            s.mean.fwt,
            s.std.fwt,
            s.mean.nbt,
            s.std.nbt,
            s.mean.auc,
            s.std.auc,
            s.mean.final_sr,
            s.std.final_sr
        ));
    }
    out
}

/// The success matrix as a markdown table in percent; unevaluated cells show `·`.
pub fn matrix_markdown(r: &SuccessMatrix) -> String {
    let mut out = String::from("| after task |");
    for t in r.tasks() {
        out.push_str(&format!(" {t} |"));
    }
    out.push_str("\n|---|");
    out.push_str(&"---|".repeat(r.tasks().len()));
    out.push('\n');
    for (i, row) in r.rows().iter().enumerate() {
        out.push_str(&format!("| {} |", i + 1));
        for cell in row {
            match cell {
                Some(v) => out.push_str(&format!(" {:.0} |", 100.0 * v)),
                None => out.push_str(" · |"),
            }
        }
        out.push('\n');
    }
    out
}
