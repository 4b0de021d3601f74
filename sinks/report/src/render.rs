//! Human-readable renderings: the metrics table in markdown and CSV, the matrix in markdown.

use crate::bootstrap::{Comparison, Interval};
use crate::matrix::SuccessMatrix;
use crate::measure::Measure;
use crate::metrics::MetricSummary;

/// A value as `measure` shows it: success rates in percent with one decimal, errors in their
/// own unit with three.
fn shown(measure: Measure, v: f64) -> String {
    if measure == Measure::ActionError {
        format!("{v:.3}")
    } else {
        format!("{:.1}", 100.0 * v)
    }
}

fn cell(measure: Measure, mean: f64, std: f64, seeds: usize) -> String {
    // NaN is a metric the protocol does not define (FWT / NBT of the multitask bound).
    if mean.is_nan() {
        "n/a".into()
    } else if seeds > 1 {
        format!("{} ± {}", shown(measure, mean), shown(measure, std))
    } else {
        shown(measure, mean)
    }
}

/// An interval in the measure's display unit: `mean [lo, hi]`.
fn cell_ci(measure: Measure, i: &Interval) -> String {
    if i.mean.is_nan() {
        "n/a".into()
    } else {
        format!(
            "{} [{}, {}]",
            shown(measure, i.mean),
            shown(measure, i.lo),
            shown(measure, i.hi)
        )
    }
}

/// The measure a table of `rows` shows: the first row's (success rates for no rows).
fn rows_measure(rows: &[(String, MetricSummary)]) -> Measure {
    rows.first()
        .map_or(Measure::SuccessRate, |(_, s)| s.mean.measure)
}

/// A markdown table with one row per method: with two or more seeds `mean [95% interval]`,
/// the Student-t interval over the seeds, else the mean (`± std` where there is one); `n/a`
/// where a metric is undefined, as FWT and NBT are for the multitask bound. Where the
/// per-episode values are known a second table gives the percentile bootstrap over seeds and
/// episodes, said to be that. Success rates are in percent under the paper's FWT, NBT, AUC and
/// Final SR; offline action errors in their own unit under the names of what the same formulas
/// give there ([`Measure::metric_titles`]: error when learned, forgetting as a rise of error,
/// mean and final error, each lower-is-better).
pub fn metrics_markdown(rows: &[(String, MetricSummary)]) -> String {
    let measure = rows_measure(rows);
    let header = format!(
        "| method | seeds | {} |\n|---|---|---|---|---|---|\n",
        measure.metric_titles().join(" | ")
    );
    let mut out = header.clone();
    for (name, s) in rows {
        let m = s.mean.measure;
        let cells: Vec<String> = match &s.seed_t {
            Some(t) => t.as_array().iter().map(|i| cell_ci(m, i)).collect(),
            None => s
                .mean
                .as_array()
                .into_iter()
                .zip(s.std.as_array())
                .map(|(mean, d)| cell(m, mean, d, s.seeds))
                .collect(),
        };
        out.push_str(&format!(
            "| {name} | {} | {} |\n",
            s.seeds,
            cells.join(" | ")
        ));
    }
    if rows.iter().any(|(_, s)| s.seed_t.is_some()) {
        out.push_str(
            "\nIn brackets: 95% intervals over seeds (Student-t with seeds - 1 degrees of \
             freedom on the per-seed values); a method with one seed has none.\n",
        );
    }
    if rows.iter().any(|(_, s)| s.ci.is_some()) {
        out.push_str(
            "\nThe same metrics with 95% percentile-bootstrap intervals, resampling these seeds \
             and the episodes behind every cell of R (with few seeds narrower than the \
             intervals above: the resampled seeds cannot spread more than these do):\n\n",
        );
        out.push_str(&header);
        for (name, s) in rows.iter().filter(|(_, s)| s.ci.is_some()) {
            let ci = s.ci.as_ref().expect("filtered");
            let cells: Vec<String> = ci
                .as_array()
                .iter()
                .map(|i| cell_ci(s.mean.measure, i))
                .collect();
            out.push_str(&format!(
                "| {name} | {} | {} |\n",
                s.seeds,
                cells.join(" | ")
            ));
        }
    }
    out
}

/// Paired differences `a - b` of methods evaluated on the same seeds and episodes (success
/// rates in percent, errors in their unit): the Student-t interval over the per-seed
/// differences (`n/a` with one seed), then the paired bootstrap; `*` where an interval
/// excludes 0.
pub fn differences_markdown(rows: &[(String, String, Comparison)]) -> String {
    let measure = rows
        .first()
        .map_or(Measure::SuccessRate, |(_, _, d)| d.bootstrap.measure);
    let names = measure.metric_names();
    let headers: Vec<String> = ["t", "bootstrap"]
        .iter()
        .flat_map(|how| names.iter().map(move |n| format!("{n} ({how})")))
        .collect();
    let mut out = format!("| a - b | seeds | {} |\n", headers.join(" | "));
    out.push_str(&format!("|---|---|{}\n", "---|".repeat(2 * names.len())));
    let marked = |m: Measure, i: &Interval| {
        let mark = match i.sign() {
            std::cmp::Ordering::Equal => "",
            _ if i.mean.is_nan() || i.lo.is_nan() => "",
            _ => " *",
        };
        format!("{}{mark}", cell_ci(m, i))
    };
    for (a, b, d) in rows {
        let m = d.bootstrap.measure;
        let t_cells: Vec<String> = match &d.seed_t {
            Some(t) => t.as_array().iter().map(|i| marked(m, i)).collect(),
            None => vec!["n/a".into(); 4],
        };
        let boot: Vec<String> = d
            .bootstrap
            .as_array()
            .iter()
            .map(|i| marked(m, i))
            .collect();
        out.push_str(&format!(
            "| {a} - {b} | {} | {} | {} |\n",
            d.bootstrap.seeds,
            t_cells.join(" | "),
            boot.join(" | ")
        ));
    }
    out.push_str(
        "\n`*`: the 95% interval of the paired difference excludes 0. (t): Student-t over the \
         per-seed differences (same seeds for both methods; n/a with one seed). (bootstrap): \
         percentile bootstrap resampling the seeds and the evaluation episodes, the same \
         indices for both methods.\n",
    );
    out
}

/// The same table as CSV, rates in `[0, 1]` with separate std columns; an undefined metric
/// (FWT and NBT of the multitask bound) is an empty cell. For action errors the file starts
/// with `# measure: action_error` and the columns are named as errors
/// ([`Measure::metric_slugs`]: `error_when_learned`, `error_rise`, `mean_error`,
/// `final_error`), the values in the error's unit.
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
    let measure = rows_measure(rows);
    let mut out = String::new();
    if measure != Measure::SuccessRate {
        out.push_str(&format!("# measure: {}\n", measure.slug()));
    }
    out.push_str("method,seeds");
    for slug in measure.metric_slugs() {
        out.push_str(&format!(",{slug},{slug}_std"));
    }
    out.push('\n');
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
