//! `stellar run`: a continual-learning experiment on a recorded dataset.

use std::path::PathBuf;

use crate::config::{StellarConfig, Variant};
use crate::run::{Experiment, RunResult, run_experiment_with, summary_rows};

/// Arguments of `stellar run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// A LeRobot v3.0 / v2.1 dataset whose tasks are learned one after another.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Configuration file (TOML, over its preset).
    #[arg(long, conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Shipped preset (cpu-small, cw10-cpu, paper) when no --config is given.
    #[arg(long, default_value = "cpu-small")]
    pub preset: String,
    /// Tasks in learning order (names or instructions), comma separated; default all, in dataset order.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Variants to compare (er, wo_vae, wo_ks, t_stellar); default the configuration's.
    #[arg(long, value_delimiter = ',', value_parser = parse_variant)]
    pub variants: Vec<Variant>,
    /// Seeds per variant, comma separated; default the configuration's.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Timely worker threads (ingestion and encoding scale with them; training runs on worker 0).
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// Report folder (R per seed as CSV, metrics.md / .csv, heatmaps, curves; checkpoints
    /// after every task in `checkpoints/<variant>_seed<seed>/`).
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    /// Continue every (variant, seed) from its last complete checkpoint in `--out` instead of
    /// starting over; the configuration, dataset and tasks must be the same.
    #[arg(long)]
    pub resume: bool,
    /// Rerun recording: an `.rrd` path, a live viewer (`rerun+http://127.0.0.1:9876/proxy`,
    /// start one with `rerun`), or `none`; default `<out>/stellar.rrd` (one file per run when
    /// several run).
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
}

/// Parses a variant name as the configuration spells it.
pub fn parse_variant(s: &str) -> Result<Variant, String> {
    let quoted = format!("variant = \"{s}\"");
    #[derive(serde::Deserialize)]
    struct V {
        variant: Variant,
    }
    toml::from_str::<V>(&quoted)
        .map(|v| v.variant)
        .map_err(|_| {
            format!("unknown variant `{s}` (er, wo_vae, wo_ks, t_stellar, ts_stellar, multitask)")
        })
}

/// Prints every success matrix and the metrics side by side.
pub fn print_results(results: &[RunResult]) {
    for r in results {
        println!(
            "\nR, {} seed {} ({:.0} s):\n{}",
            r.variant.label(),
            r.seed,
            r.seconds,
            stellar_report::matrix_markdown(&r.matrix)
        );
    }
    println!(
        "{}",
        stellar_report::metrics_markdown(&summary_rows(results))
    );
}

/// Runs `stellar run`.
pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(path) => StellarConfig::from_file(path)?,
        None => StellarConfig::preset(&args.preset)?,
    };
    let exp = Experiment {
        dataset: args.dataset.clone(),
        tasks: args.tasks.clone(),
        variants: if args.variants.is_empty() {
            vec![cfg.variant]
        } else {
            args.variants.clone()
        },
        seeds: if args.seeds.is_empty() {
            vec![cfg.seed]
        } else {
            args.seeds.clone()
        },
        workers: args.workers.max(1),
        out: args.out.clone(),
        rerun: crate::rerun_log::rerun_arg(args.rerun.as_deref(), &args.out)?,
    };
    let results = run_experiment_with(&cfg, &exp, args.resume)?;
    print_results(&results);
    println!("report: {}", args.out.join("metrics.md").display());
    Ok(())
}
