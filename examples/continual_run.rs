//! A continual-learning run from a program: T-Stellar and ER on a LeRobot dataset with the
//! `cpu-small` preset, task after task, evaluated closed loop in Meta-World.
//!
//! Data: a LeRobot v3.0 dataset of Meta-World tasks, e.g. from
//! `scripts/stellar export --tasks hammer-v3,push-wall-v3 --episodes-per-task 10 --out data/cw2`.
//!
//! Run: `cargo run --release -p stellar --example continual_run -- data/cw2 [steps_per_task=300]`

use std::path::PathBuf;

use stellar::config::{PolicyVariant, StellarConfig, Variant};
use stellar::run::{Experiment, run_experiment, summary_rows};
use stellar_rerun::SinkTarget;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dataset = PathBuf::from(
        args.next()
            .ok_or_else(|| anyhow::anyhow!("usage: continual_run DATASET [STEPS]"))?,
    );
    let mut cfg = StellarConfig::preset("cpu-small")?;
    if let Some(steps) = args.next() {
        cfg.train.schedule.steps_per_task = steps.parse()?;
    }
    let exp = Experiment {
        dataset,
        tasks: Vec::new(),
        variants: vec![
            Variant::Continual(PolicyVariant::TStellar),
            Variant::Continual(PolicyVariant::Er),
        ],
        seeds: vec![0],
        workers: 1,
        cluster: stellar::cluster::Cluster::single(),
        out: PathBuf::from("runs/example"), // One recording per run: runs/example/stellar_<variant>_seed0.rrd.
        rerun: Some(SinkTarget::File(PathBuf::from("runs/example/stellar.rrd"))),
        follow: None,
        config_origin: "test".into(),
        stop: Default::default(),
    };
    let results = run_experiment(&cfg, &exp)?;
    for r in &results {
        println!(
            "{:?}: {:.0} s\n{}",
            r.variant,
            r.seconds,
            stellar_report::matrix_markdown(&r.matrix)
        );
    }
    println!(
        "{}",
        stellar_report::metrics_markdown(&summary_rows(&results))
    );
    Ok(())
}
