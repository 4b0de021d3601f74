//! `stellar run`: a continual-learning experiment on a recorded dataset.

use std::path::PathBuf;

use crate::config::{StellarConfig, Variant};
use crate::run::{Experiment, RunResult, Start, run_experiment_with, summary_rows};

/// Where a configuration came from, for error messages: the file, or the preset.
pub fn config_origin(config: Option<&std::path::Path>, preset: &str) -> String {
    match config {
        Some(p) => p.display().to_string(),
        None => format!("preset `{preset}`"),
    }
}

/// A flag that SIGINT and SIGTERM set: the run stops after its last complete checkpoint. A
/// second signal ends the process at once.
pub fn stop_on_signals() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM] {
        // The second signal of a kind terminates (the flag is already set by the first).
        signal_hook::flag::register_conditional_shutdown(signal, 1, std::sync::Arc::clone(&stop))?;
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Arguments of `stellar run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// A LeRobot v3.0 / v2.1 dataset whose tasks are learned one after another; or HDF5 data
    /// (a LIBERO / robomimic `.hdf5` file or folder of them, one task per file; an AgiBot World
    /// folder), imported first into `<out>/imported/<name>` (reused by later runs).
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
    /// Variants to compare (er, wo_vae, wo_ks, t_stellar, ts_stellar; the baselines mode,
    /// seqft, seqlora; multitask); default the configuration's. `stellar config` says what
    /// each routes on and replays.
    #[arg(long, value_delimiter = ',', value_parser = parse_variant)]
    pub variants: Vec<Variant>,
    /// Seeds per variant, comma separated; default the configuration's.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Timely worker threads (ingestion and encoding scale with them; training runs on worker 0).
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// A timely cluster of several processes (every process runs the same command with its
    /// own `-p`; process 0 trains and writes `--out`).
    #[command(flatten)]
    pub cluster: crate::cluster::ClusterArgs,
    /// Report folder (R per seed as CSV, metrics.md / .csv, heatmaps, curves; checkpoints
    /// after every task in `checkpoints/<variant>_seed<seed>/`).
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    /// Continue every (variant, seed) from its last complete checkpoint in `--out` instead of
    /// starting over; the configuration, dataset and tasks must be the same (with --follow:
    /// the configuration and dataset; the stream goes on after the tasks learned).
    #[arg(long)]
    pub resume: bool,
    /// Keep the graph alive and learn tasks as they arrive in the dataset (an open stream):
    /// a task is complete after `--episodes-per-task` episodes or when `stellar close` lists
    /// it; the run ends when `stellar close --end` says so, or on SIGINT / SIGTERM (after the
    /// last complete checkpoint).
    #[arg(long)]
    pub follow: bool,
    /// With --follow: a task is complete once this many of its episodes have arrived.
    #[arg(long, requires = "follow")]
    pub episodes_per_task: Option<usize>,
    /// Rerun recording: an `.rrd` path, a live viewer (`rerun+http://127.0.0.1:9876/proxy`,
    /// start one with `rerun`), or `none`; default `<out>/stellar.rrd` (one file per run when
    /// several run).
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
    /// How each row of R is measured: `sim` (closed-loop success in the simulator that knows
    /// the tasks: Meta-World or LIBERO), `offline` (action error on the last `eval.holdout`
    /// fraction of each task's episodes, held out of training; lower is better), `none`, or
    /// `auto` (sim when Meta-World or LIBERO knows every task of the dataset, by name or
    /// instruction, else offline). Overrides `eval.mode` of the configuration.
    #[arg(long, value_name = "MODE")]
    pub eval: Option<stellar_eval::EvalMode>,
}

/// Parses a variant name as the configuration spells it.
pub fn parse_variant(s: &str) -> Result<Variant, String> {
    s.parse()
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
    let mut cfg = match &args.config {
        Some(path) => StellarConfig::from_file(path)?,
        None => StellarConfig::preset(&args.preset)?,
    };
    if let Some(mode) = args.eval {
        cfg.eval.mode = mode;
    }
    let dataset = if args.follow {
        if crate::import::detect(&args.dataset) == Some(crate::import::DatasetFormat::Hdf5) {
            anyhow::bail!(
                "{}: --follow follows a LeRobot dataset as it grows; import HDF5 data first (`stellar import`)",
                args.dataset.display()
            );
        }
        args.dataset.clone()
    } else {
        crate::import::resolve_dataset(&args.dataset, &args.out)?
    };
    let exp = Experiment {
        dataset,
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
        cluster: crate::cluster::Cluster::from_args(&args.cluster)?,
        out: args.out.clone(),
        rerun: crate::rerun_log::rerun_arg(args.rerun.as_deref(), &args.out)?,
        follow: args.follow.then_some(args.episodes_per_task),
        config_origin: config_origin(args.config.as_deref(), &args.preset),
        stop: stop_on_signals()?,
    };
    if args.episodes_per_task == Some(0) {
        anyhow::bail!("--episodes-per-task must be at least 1");
    }
    if args.follow && !args.tasks.is_empty() {
        anyhow::bail!("--follow learns the tasks in the order they arrive; drop --tasks");
    }
    let start = if args.resume {
        Start::Resume
    } else {
        Start::Fresh
    };
    let results = run_experiment_with(&cfg, &exp, &start)?;
    // A batch run a signal stopped did not finish: say so in the exit status, so that scripts
    // (`scripts/bench_cw10.sh`) resume it rather than count it done. An open stream ends on a
    // signal by design.
    let interrupted = !args.follow && exp.stop.load(std::sync::atomic::Ordering::SeqCst);
    if !exp.cluster.leads() {
        if interrupted {
            anyhow::bail!(
                "process {} of {}: stopped by a signal; the cluster stopped with it, and \
                 process 0's `--resume` continues from its last checkpoint",
                exp.cluster.process,
                exp.cluster.processes()
            );
        }
        println!(
            "process {} of {}: done (process 0 writes the report)",
            exp.cluster.process,
            exp.cluster.processes()
        );
        return Ok(());
    }
    if results.is_empty() {
        println!("stopped before any task was learned; nothing to report");
    } else {
        print_results(&results);
    }
    if interrupted {
        anyhow::bail!(
            "stopped by a signal before the run finished; `--resume` continues it from its last \
             checkpoint in {}",
            args.out.display()
        );
    }
    if results.is_empty() {
        return Ok(());
    }
    println!("report: {}", args.out.join("metrics.md").display());
    Ok(())
}
