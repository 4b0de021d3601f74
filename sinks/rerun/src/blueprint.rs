//! The viewer's layout of a run: the knowledge space (3-D, the largest view), the expert usage
//! and the success matrix R beside it, the curves (success per task, K, the losses) below.
//! Sent with every recording ([`crate::RerunSink::open`]), so the desktop and the web viewer
//! open on the same layout, live or from a file.

use rerun::blueprint::{
    BarChartView, Blueprint, ContainerLike, Horizontal, Spatial3DView, Tabs, TensorView,
    TimeSeriesView, Vertical,
};

use crate::entity;

/// Names of the blueprint's views (the `rerun` CLI shows them in the recording's blueprint).
pub const VIEWS: [&str; 6] = [
    "Knowledge space",
    "Expert usage",
    "Success matrix R",
    "Success per task",
    "Knowledge components K",
    "Training loss",
];

/// The layout of a training run.
pub fn run_blueprint() -> Blueprint {
    let knowledge = Spatial3DView::new(VIEWS[0]).with_origin(format!("/{}", entity::KNOWLEDGE));
    let usage = BarChartView::new(VIEWS[1]).with_origin("/experts/usage");
    let matrix = TensorView::new(VIEWS[2]).with_origin(format!("/{}", entity::SUCCESS_MATRIX));
    let success = TimeSeriesView::new(VIEWS[3]).with_origin("/eval/success");
    let components =
        TimeSeriesView::new(VIEWS[4]).with_origin(format!("/{}", entity::COMPONENT_COUNT));
    let loss = TimeSeriesView::new(VIEWS[5]).with_origin("/train/loss");
    let right: Vec<ContainerLike> = vec![usage.into(), matrix.into()];
    let top: Vec<ContainerLike> = vec![
        knowledge.into(),
        Vertical::new(right).with_row_shares([1.0, 1.0]).into(),
    ];
    let curves: Vec<ContainerLike> = vec![success.into(), components.into(), loss.into()];
    let root: Vec<ContainerLike> = vec![
        Horizontal::new(top).with_column_shares([3.0, 2.0]).into(),
        Tabs::new(curves).into(),
    ];
    Blueprint::new(Vertical::new(root).with_row_shares([3.0, 1.0]))
        // The actions, deployment and anything else logged stay reachable from the panel.
        .with_auto_views(false)
}
