//! `stellar continue`: a finished run learns the tasks it has not seen yet.

use std::path::PathBuf;

use crate::config::{StellarConfig, Variant};
use crate::run::{Experiment, Start, run_experiment_with};

/// Arguments of `stellar continue`.
#[derive(Debug, clap::Args)]
pub struct ContinueArgs {
    /// The finished run's report folder (`stellar run --out`): its `config.toml` and its
    /// checkpoints (`checkpoints/<variant>_seed<seed>/`).
    #[arg(long, value_name = "RUN_DIR")]
    pub from: PathBuf,
    /// A dataset holding the run's tasks first (same instructions, same order) and more.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Report folder of the continued run (default: the run's own folder, which grows).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timely worker threads.
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// Rerun recording, as for `stellar run` (default `<out>/stellar.rrd`).
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
}

/// The (variant, seed) runs whose checkpoints a report folder holds.
pub fn checkpointed_runs(run_dir: &std::path::Path) -> anyhow::Result<Vec<(Variant, u64)>> {
    let dir = run_dir.join("checkpoints");
    let entries = std::fs::read_dir(&dir)
        .map_err(|e| anyhow::anyhow!("{}: no checkpoints to continue from: {e}", dir.display()))?;
    let mut runs = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some((slug, seed)) = name.rsplit_once("_seed") else {
            continue;
        };
        let (Ok(variant), Ok(seed)) = (
            crate::commands::run::parse_variant(slug),
            seed.parse::<u64>(),
        ) else {
            continue;
        };
        if entry.path().join(crate::checkpoint::LATEST).is_file() {
            runs.push((variant, seed));
        }
    }
    runs.sort_by_key(|(v, s)| (v.slug(), *s));
    if runs.is_empty() {
        anyhow::bail!("{}: no complete checkpoint to continue from", dir.display());
    }
    Ok(runs)
}

/// Runs `stellar continue`.
pub fn run(args: &ContinueArgs) -> anyhow::Result<()> {
    let config_path = args.from.join(crate::run::CONFIG_FILE);
    let cfg = StellarConfig::from_file(&config_path)?;
    let runs = checkpointed_runs(&args.from)?;
    let mut variants: Vec<Variant> = Vec::new();
    let mut seeds: Vec<u64> = Vec::new();
    for (v, s) in &runs {
        if !variants.contains(v) {
            variants.push(*v);
        }
        if !seeds.contains(s) {
            seeds.push(*s);
        }
    }
    let out = args.out.clone().unwrap_or_else(|| args.from.clone());
    let exp = Experiment {
        dataset: args.dataset.clone(),
        tasks: Vec::new(),
        variants,
        seeds,
        workers: args.workers.max(1),
        cluster: crate::cluster::Cluster::single(),
        out: out.clone(),
        rerun: crate::rerun_log::rerun_arg(args.rerun.as_deref(), &out)?,
        follow: None,
        config_origin: config_path.display().to_string(),
        stop: crate::commands::run::stop_on_signals()?,
    };
    let results = run_experiment_with(&cfg, &exp, &Start::Continue(args.from.clone()))?;
    crate::commands::run::print_results(&results);
    println!("report: {}", out.join("metrics.md").display());
    Ok(())
}
