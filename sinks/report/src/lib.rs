//! Stellar's report sink: the continual-learning success matrix `R`, the metrics the paper
//! reports (FWT, NBT, AUC, Final SR) with their mean and standard deviation over seeds, their
//! Student-t intervals over seeds and bootstrap intervals over seeds and episodes, and
//! renderings as CSV, markdown and PNG (heatmap of `R`, success curves); and a run's loss log
//! with its loss curves.
//!
//! ```
//! use stellar_report::{ClMetrics, SuccessMatrix};
//! let r = SuccessMatrix::from_rows(&[vec![1.0, 0.0], vec![0.5, 1.0]]).unwrap();
//! let m = ClMetrics::from_matrix(&r);
//! assert_eq!(m.fwt, 1.0);
//! assert_eq!(m.nbt, 0.25);
//! assert_eq!(m.final_sr, 0.75);
//! ```
#![forbid(missing_docs)]

mod bootstrap;
mod csv;
mod error;
mod losses;
mod matrix;
mod measure;
mod metrics;
mod plot;
mod render;
mod seeds;
mod tsne;

pub use crate::bootstrap::{
    Comparison, Interval, IntervalMethod, MetricIntervals, RunSamples, bootstrap_metrics, compare,
    paired_difference,
};
pub use crate::csv::{parse_csv, read_csv, to_csv, write_csv};
pub use crate::error::{Error, Result};
pub use crate::losses::{LOSS_HEADER, LossLog, LossRow, losses_csv, read_losses};
pub use crate::matrix::SuccessMatrix;
pub use crate::measure::Measure;
pub use crate::metrics::{ClMetrics, MetricSummary};
pub use crate::plot::{
    metric_bars_title, plot_embedding, plot_losses, plot_metric_bars, plot_run,
    plot_success_curves, plot_success_heatmap,
};
pub use crate::render::{differences_markdown, matrix_markdown, metrics_csv, metrics_markdown};
pub use crate::seeds::{
    paired_seed_intervals, seed_intervals, student_t_cdf, student_t_quantile, t_interval,
};
pub use crate::tsne::{TsneConfig, tsne};
