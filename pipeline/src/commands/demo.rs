//! `stellar demo`: the whole system on a small Meta-World sequence, from nothing.

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use stellar_sim::{CW10, ExportConfig, ExportEvent, export_demos};

use crate::config::{PolicyVariant, StellarConfig, Variant};
use crate::run::{Experiment, run_experiment};

/// Arguments of `stellar demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// How many CW10 tasks, in Continual World's order.
    #[arg(long, default_value_t = 3)]
    pub tasks: usize,
    /// Scripted-expert demonstrations per task.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Shipped preset: `cw10-cpu` (the CW10 benchmark's, sized for 2 cores) or `cpu-small`.
    #[arg(long, default_value = "cw10-cpu")]
    pub preset: String,
    /// Record and learn from two 64x64 cameras too (about 4x slower on CPU; the default is the
    /// state-only benchmark setting, docs/RESULTS.md).
    #[arg(long)]
    pub images: bool,
    /// Training steps per task (overrides the preset).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Evaluation rollouts per task and stage (overrides the preset).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Report folder.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Where the exported dataset is cached (default: `datasets/` in Stellar's cache,
    /// `$STELLAR_CACHE`, else `~/.cache/stellar`).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Timely worker threads.
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// Rerun recording: an `.rrd` path, a live viewer (`rerun+http://127.0.0.1:9876/proxy`,
    /// start one with `rerun`), or `none`; default `<out>/stellar.rrd` (one file per run when
    /// several run).
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
}

/// Runs `stellar demo`: export (once, cached), then T-Stellar and ER through the pipeline.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let n = args.tasks.clamp(1, CW10.len());
    let observation = if args.images { "64px" } else { "state" };
    let dataset = args.dataset.clone().unwrap_or_else(|| {
        stellar_sim::cache_dir().join(format!(
            "datasets/cw10-first{n}-{}eps-{observation}",
            args.episodes
        ))
    });
    if !dataset.join("meta/info.json").is_file() {
        if dataset.exists() {
            std::fs::remove_dir_all(&dataset).map_err(|e| {
                anyhow::anyhow!("removing the incomplete export {}: {e}", dataset.display())
            })?;
        }
        let mut export = ExportConfig::cw10(&dataset, args.episodes);
        export.tasks.truncate(n);
        if !args.images {
            export.sim.cameras.clear();
        }
        let pb = ProgressBar::new((n * args.episodes) as u64);
        pb.set_style(
            ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        pb.set_prefix("export demos");
        let report = export_demos(&export, &mut |event| match event {
            ExportEvent::Attempt { task, success, .. } => {
                if success {
                    pb.inc(1);
                }
                pb.set_message(task.to_string());
            }
            ExportEvent::TaskDone(t) => crate::sinks::say_bar(
                &pb,
                format!(
                    "  {}: {} demos, expert success {:.0}% over {} attempts",
                    t.task,
                    t.episodes,
                    100.0 * t.success_rate(),
                    t.attempts
                ),
            ),
        })?;
        pb.finish_with_message(format!("{:.0} s", report.seconds));
        crate::sinks::say_bar(
            &pb,
            format!("exported {} in {:.0} s", dataset.display(), report.seconds),
        );
    }
    let mut cfg = StellarConfig::preset(&args.preset)?;
    if let Some(steps) = args.steps {
        cfg.train.schedule.steps_per_task = steps;
        cfg.train.schedule.n_max = steps;
    }
    if let Some(e) = args.eval_episodes {
        cfg.eval.episodes_per_task = e;
    }
    let exp = Experiment {
        dataset,
        tasks: Vec::new(),
        variants: vec![
            Variant::Continual(PolicyVariant::TStellar),
            Variant::Continual(PolicyVariant::Er),
        ],
        seeds: vec![cfg.seed],
        workers: args.workers.max(1),
        cluster: crate::cluster::Cluster::single(),
        out: args.out.clone(),
        rerun: crate::rerun_log::rerun_arg(args.rerun.as_deref(), &args.out)?,
        follow: None,
        config_origin: format!("preset `{}`", args.preset),
        stop: crate::commands::run::stop_on_signals()?,
    };
    let results = run_experiment(&cfg, &exp)?;
    crate::commands::run::print_results(&results);
    println!("report: {}", args.out.join("metrics.md").display());
    Ok(())
}
