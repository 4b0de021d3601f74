//! Pictures of a run: the success matrix as a heatmap and the success curve of every task; and
//! of an experiment: the methods' metrics side by side.
//!
//! PNGs drawn with plotters and a bundled DejaVu Sans (no system fonts needed).

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::error::{Error, Result};
use crate::matrix::SuccessMatrix;
use crate::metrics::MetricSummary;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bundled file is a valid TrueType font; failure would only drop the labels.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn plot_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Matrix {
        origin: path.display().to_string(),
        message: format!("drawing the plot failed: {e}"),
    }
}

/// Draws the chart's legend at `position` (on a translucent white box) and writes `root` to
/// `path`.
fn legend_and_write<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    root: &DrawingArea<BitMapBackend<'a>, Shift>,
    position: SeriesLabelPosition,
    path: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))?;
    Ok(())
}

/// `text` cut to `max` characters with an ellipsis (instructions make long labels).
fn short(text: &str, max: usize) -> String {
    if text.chars().count() <= max {
        text.to_string()
    } else {
        format!("{}…", text.chars().take(max - 1).collect::<String>())
    }
}

/// How good a cell is in `[0, 1]` (1 best): a success rate itself; an action error relative
/// to the largest of the matrix (0 error best).
fn goodness(r: &SuccessMatrix, v: f64) -> f64 {
    if r.measure().higher_is_better() {
        v
    } else {
        1.0 - v / largest(r)
    }
}

/// The largest value of the matrix (at least a tiny positive number).
fn largest(r: &SuccessMatrix) -> f64 {
    r.rows()
        .iter()
        .flatten()
        .flatten()
        .fold(1e-12f64, |a, &b| a.max(b))
}

/// A cell as text: success in percent, an error with three significant digits.
fn cell_text(r: &SuccessMatrix, v: f64) -> String {
    if r.measure().higher_is_better() {
        format!("{:.0}", 100.0 * v)
    } else {
        format!("{v:.3}")
    }
}

/// White (0) to dark blue (1).
fn shade(v: f64) -> RGBColor {
    let t = v.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(lerp(247.0, 8.0), lerp(251.0, 48.0), lerp(255.0, 107.0))
}

/// Draws `R` as a heatmap, rows = learning stages, columns = tasks, with the value in each cell.
pub fn plot_success_heatmap(r: &SuccessMatrix, title: &str, path: &Path) -> Result<()> {
    register_font();
    let m = r.tasks().len();
    let stages = r.stages();
    let cell = 60u32;
    let width = 330 + cell * m as u32;
    let height = 120 + cell * stages as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(250)
        // A segmented range `0..n` has n + 1 segments, hence the `- 1`.
        .build_cartesian_2d(
            (0..m - 1).into_segmented(),
            (0..stages - 1).into_segmented(),
        )
        .map_err(|e| plot_error(path, e))?;
    let tasks = r.tasks().to_vec();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(m)
        .y_labels(stages)
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(j) => format!("task {}", j + 1),
            _ => String::new(),
        })
        .y_label_formatter(&|v| match v {
            // The first stage is drawn at the top.
            SegmentValue::CenterOf(y) if *y < stages => {
                format!(
                    "after {}",
                    tasks.get(stages - 1 - y).cloned().unwrap_or_default()
                )
            }
            _ => String::new(),
        })
        .x_desc("evaluated task")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for i in 0..stages {
        // Row 0 (first stage) at the top.
        let y = stages - 1 - i;
        for j in 0..m {
            let value = r.get(i, j);
            let colour = value.map_or(RGBColor(230, 230, 230), |v| shade(goodness(r, v)));
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (SegmentValue::Exact(j), SegmentValue::Exact(y)),
                        (SegmentValue::Exact(j + 1), SegmentValue::Exact(y + 1)),
                    ],
                    colour.filled(),
                )))
                .map_err(|e| plot_error(path, e))?;
            if let Some(v) = value {
                let text_colour = if goodness(r, v) > 0.5 { WHITE } else { BLACK };
                chart
                    .draw_series(std::iter::once(Text::new(
                        cell_text(r, v),
                        (SegmentValue::CenterOf(j), SegmentValue::CenterOf(y)),
                        ("sans-serif", 16).into_font().color(&text_colour),
                    )))
                    .map_err(|e| plot_error(path, e))?;
            }
        }
    }
    root.present().map_err(|e| plot_error(path, e))?;
    Ok(())
}

/// Draws one line per task: its success (or action error) at every stage from the one it was
/// learned in.
pub fn plot_success_curves(r: &SuccessMatrix, title: &str, path: &Path) -> Result<()> {
    register_font();
    let stages = r.stages();
    // Success in percent; an error as it is, up to the matrix's largest.
    let (scale, top, y_desc) = if r.measure().higher_is_better() {
        (100.0, 100.0, "success (%)".to_string())
    } else {
        (1.0, largest(r) * 1.1, r.measure().label().to_string())
    };
    let root = BitMapBackend::new(path, (720, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.8f64..(stages as f64 + 0.2), 0.0f64..top)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_labels(stages.min(20))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("tasks learned")
        .y_desc(y_desc)
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (j, name) in r.tasks().iter().enumerate().take(stages) {
        let colour = Palette99::pick(j).to_rgba();
        let points: Vec<(f64, f64)> = (j..stages)
            .filter_map(|i| r.get(i, j).map(|v| ((i + 1) as f64, scale * v)))
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
            .map_err(|e| plot_error(path, e))?
            .label(short(name, 40))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(
                points
                    .into_iter()
                    .map(|p| Circle::new(p, 3, colour.filled())),
            )
            .map_err(|e| plot_error(path, e))?;
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::LowerLeft, path)
}

/// A run's pictures in `dir`: `<stem>_heatmap.png` and, unless `r` is joint (one evaluation
/// per task, nothing to draw over time), `<stem>_curves.png`; titled "`method`: ... (`which`)".
/// Returns the files written.
pub fn plot_run(
    r: &SuccessMatrix,
    method: &str,
    which: &str,
    dir: &Path,
    stem: &str,
) -> Result<Vec<std::path::PathBuf>> {
    if r.measure() == crate::Measure::NotEvaluated {
        // Nothing to draw.
        return Ok(Vec::new());
    }
    let heatmap = dir.join(format!("{stem}_heatmap.png"));
    let (matrix, per_task) = if r.measure().higher_is_better() {
        ("success matrix", "success per task")
    } else {
        (
            "action-error matrix",
            "action error per task (lower is better)",
        )
    };
    plot_success_heatmap(r, &format!("{method}: {matrix} ({which})"), &heatmap)?;
    let mut written = vec![heatmap];
    if !r.is_joint() {
        let curves = dir.join(format!("{stem}_curves.png"));
        plot_success_curves(r, &format!("{method}: {per_task} ({which})"), &curves)?;
        written.push(curves);
    }
    Ok(written)
}

/// The title of [`plot_metric_bars`] for `rows`: what its whiskers are.
pub fn metric_bars_title(rows: &[(String, MetricSummary)]) -> &'static str {
    if rows.iter().all(|(_, s)| s.seed_t.is_some()) {
        "metrics: mean and 95% Student-t interval over seeds"
    } else if rows
        .iter()
        .all(|(_, s)| s.seed_t.is_some() || s.ci.is_some())
    {
        "metrics: mean and 95% interval (t over seeds; one seed: bootstrap over its episodes)"
    } else {
        "metrics: mean ± std over seeds"
    }
}

/// The whisker of metric `k` (0 FWT .. 3 Final SR): the 95% t interval over seeds, else the
/// bootstrap interval, else mean +- std.
fn whisker(s: &MetricSummary, k: usize) -> (f64, f64) {
    if let Some(t) = &s.seed_t {
        let i = t.as_array()[k];
        if i.lo.is_finite() {
            return (i.lo, i.hi);
        }
    }
    if let Some(ci) = &s.ci {
        let i = ci.as_array()[k];
        return (i.lo, i.hi);
    }
    let (m, d) = (s.mean.as_array()[k], s.std.as_array()[k]);
    let d = if d.is_finite() { d } else { 0.0 };
    (m - d, m + d)
}

/// The metrics of several methods side by side: for each method a group of bars (FWT, NBT,
/// AUC, Final SR, in percent; for offline action errors the same four named as errors and in
/// the error's unit, [`crate::Measure::metric_names`]) with whiskers: the 95% Student-t
/// interval over seeds where there are two or more, else the bootstrap interval where the
/// summary has one, else one standard deviation over seeds. A metric that
/// does not apply (NaN: FWT and NBT of the multitask bound) has no bar.
pub fn plot_metric_bars(rows: &[(String, MetricSummary)], title: &str, path: &Path) -> Result<()> {
    register_font();
    if rows.is_empty() {
        return Err(plot_error(path, "no methods to draw"));
    }
    let measure = rows[0].1.mean.measure;
    let scale = measure.display_scale();
    let metrics = measure.metric_names();
    let colours = [
        RGBColor(66, 133, 244),
        RGBColor(234, 67, 53),
        RGBColor(251, 188, 5),
        RGBColor(52, 168, 83),
    ];
    let width = (160 + 150 * rows.len() as u32).max(560);
    let root = BitMapBackend::new(path, (width, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let top = rows
        .iter()
        .flat_map(|(_, s)| (0..4).map(|k| scale * whisker(s, k).1))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    // Headroom for the legend above the tallest whisker (percent: at least 10; errors: any
    // positive range).
    let y_max = if measure == crate::Measure::ActionError {
        (top * 1.35).max(1e-6)
    } else {
        (top * 1.35).max(10.0)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0f64..rows.len() as f64, 0.0f64..y_max)
        .map_err(|e| plot_error(path, e))?;
    let names: Vec<String> = rows
        .iter()
        .map(|(n, s)| format!("{n} (n={})", s.seeds))
        .collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(rows.len() * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            // Label only the centre of each group.
            if (x - i as f64 - 0.5).abs() < 1e-6 {
                names.get(i).map(|n| short(n, 24)).unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(measure.display_unit())
        .draw()
        .map_err(|e| plot_error(path, e))?;
    let bar = 0.18;
    for (k, (metric, colour)) in metrics.iter().zip(colours).enumerate() {
        let mut first = true;
        for (i, (_, s)) in rows.iter().enumerate() {
            let mean = scale * s.mean.as_array()[k];
            if !mean.is_finite() {
                continue;
            }
            let (lo, hi) = whisker(s, k);
            let (lo, hi) = (scale * lo, scale * hi);
            let x0 = i as f64 + 0.14 + bar * k as f64;
            let series = chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x0 + bar * 0.9, mean)],
                    colour.filled(),
                )))
                .map_err(|e| plot_error(path, e))?;
            if first {
                series.label(*metric).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 12, y + 5)], colour.filled())
                });
                first = false;
            }
            if lo.is_finite() && hi.is_finite() && hi > lo {
                let xc = x0 + bar * 0.45;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(xc, lo.max(0.0)), (xc, hi)],
                        BLACK.stroke_width(1),
                    )))
                    .map_err(|e| plot_error(path, e))?;
            }
        }
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::UpperRight, path)
}

/// A 2-D map of points (e.g. a t-SNE of expert activations) coloured by group, one legend
/// entry per group name.
pub fn plot_embedding(
    points: &[[f64; 2]],
    groups: &[usize],
    names: &[String],
    title: &str,
    path: &Path,
) -> Result<()> {
    if points.len() != groups.len() || groups.iter().any(|&g| g >= names.len()) {
        return Err(plot_error(
            path,
            format!(
                "{} points, {} group labels, {} names",
                points.len(),
                groups.len(),
                names.len()
            ),
        ));
    }
    register_font();
    let span = |k: usize| {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p[k]), b.max(p[k]))
            });
        let pad = ((hi - lo) * 0.05).max(1e-9);
        (lo - pad)..(hi + pad)
    };
    let root = BitMapBackend::new(path, (720, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(span(0), span(1))
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .draw()
        .map_err(|e| plot_error(path, e))?;
    for (g, name) in names.iter().enumerate() {
        let colour = Palette99::pick(g).to_rgba();
        let mine: Vec<(f64, f64)> = points
            .iter()
            .zip(groups)
            .filter(|(_, k)| **k == g)
            .map(|(p, _)| (p[0], p[1]))
            .collect();
        chart
            .draw_series(mine.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| plot_error(path, e))?
            .label(short(name, 40))
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, colour.filled()));
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::UpperRight, path)
}

/// The mean of `values` over a trailing window of `window` steps (shorter at the start).
fn trailing_mean(values: &[f64], window: usize) -> Vec<f64> {
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(values.len());
    for (i, v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// A run's loss curves against its training step (all tasks end to end, a dashed line at
/// each task's start): L_total per step, and its and L_SM's mean over the last 50 steps, on a
/// log scale. `steps_per_task` places the tasks on the axis.
pub fn plot_losses(
    rows: &[crate::LossRow],
    steps_per_task: usize,
    title: &str,
    path: &Path,
) -> Result<()> {
    register_font();
    let at = |r: &crate::LossRow| (r.stage * steps_per_task + r.step) as f64;
    let drawn: Vec<&crate::LossRow> = rows
        .iter()
        .filter(|r| r.total.is_finite() && r.total > 0.0 && r.sm.is_finite() && r.sm > 0.0)
        .collect();
    let (Some(first), Some(last)) = (drawn.first(), drawn.last()) else {
        return Err(plot_error(path, "no finite positive losses to draw"));
    };
    let (lo, hi) = drawn.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), r| {
        (lo.min(r.total).min(r.sm), hi.max(r.total).max(r.sm))
    });
    let x = at(first)..(at(last) + 1.0);
    let root = BitMapBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x, (lo * 0.8..hi * 1.25).log_scale())
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("training step (all tasks)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("loss")
        // 10, 1, 0.1 rather than 1.00e1.
        .y_label_formatter(&|v| format!("{}", (v * 1e4).round() / 1e4))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    let mut stages: Vec<usize> = drawn.iter().map(|r| r.stage).collect();
    stages.dedup();
    for stage in stages.iter().skip(1) {
        let x = (stage * steps_per_task) as f64;
        chart
            .draw_series(DashedLineSeries::new(
                [(x, lo * 0.8), (x, hi * 1.25)],
                4,
                4,
                RGBColor(160, 160, 160).stroke_width(1),
            ))
            .map_err(|e| plot_error(path, e))?;
    }
    let xs: Vec<f64> = drawn.iter().map(|r| at(r)).collect();
    let total: Vec<f64> = drawn.iter().map(|r| r.total).collect();
    let sm: Vec<f64> = drawn.iter().map(|r| r.sm).collect();
    let light = RGBColor(66, 133, 244).mix(0.25);
    let series: [(&str, Vec<f64>, ShapeStyle); 3] = [
        ("L_total, each step", total.clone(), light.stroke_width(1)),
        (
            "L_total, mean of 50 steps",
            trailing_mean(&total, 50),
            RGBColor(25, 80, 200).stroke_width(2),
        ),
        (
            "L_SM, mean of 50 steps",
            trailing_mean(&sm, 50),
            RGBColor(234, 67, 53).stroke_width(2),
        ),
    ];
    for (label, values, style) in series {
        chart
            .draw_series(LineSeries::new(
                xs.iter().copied().zip(values).filter(|(_, v)| *v > 0.0),
                style,
            ))
            .map_err(|e| plot_error(path, e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::UpperRight, path)
}
