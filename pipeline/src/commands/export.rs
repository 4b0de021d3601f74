//! `stellar export`: scripted-expert Meta-World demonstrations, written as one LeRobot v3.0
//! dataset (state plus two cameras, or state only), task after task in CW10 order; with
//! `--append`, more tasks added to a dataset an earlier export made.

use std::path::PathBuf;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use stellar_sim::{CW10, ExportConfig, ExportEvent, SimConfig, VAL10, export_demos};

/// Arguments of `stellar export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Tasks in order: `cw10`, `val10` (the validation sequence presets are tuned on), or a
    /// comma-separated list of Meta-World names (`push-v3,reach-v3`).
    #[arg(long, default_value = "cw10")]
    pub tasks: String,
    /// Successful demonstrations to record per task.
    #[arg(long, default_value_t = 50)]
    pub episodes_per_task: usize,
    /// Record the state only, without camera images.
    #[arg(long)]
    pub no_images: bool,
    /// Image height and width in pixels (square images).
    #[arg(long, default_value_t = 64)]
    pub image_size: usize,
    /// Cameras to record, comma-separated.
    #[arg(long, default_value = "corner2,behindGripper")]
    pub cameras: String,
    /// Base seed of the episode configurations (same seed, same dataset).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Step limit of one expert rollout.
    #[arg(long, default_value_t = 500)]
    pub max_steps: usize,
    /// Output dataset folder (must not exist or be empty, unless --append).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Add the tasks to the dataset at --out, made by an earlier `stellar export` with the same
    /// --seed, cameras and image size. The new episodes are those one export of all the tasks
    /// (the earlier ones first) would record; readers see them all at once, when the export
    /// ends, and an interrupted append leaves the dataset as it was.
    #[arg(long)]
    pub append: bool,
}

/// Task names from `--tasks`.
fn task_list(spec: &str) -> anyhow::Result<Vec<String>> {
    let tasks: Vec<String> = if spec.eq_ignore_ascii_case("cw10") {
        CW10.iter().map(|s| s.to_string()).collect()
    } else if spec.eq_ignore_ascii_case("val10") {
        VAL10.iter().map(|s| s.to_string()).collect()
    } else {
        spec.split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    };
    if tasks.is_empty() {
        bail!("--tasks: no task names in {spec:?}");
    }
    Ok(tasks)
}

/// Runs `stellar export`.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    if args.episodes_per_task == 0 {
        bail!("--episodes-per-task must be at least 1");
    }
    if !args.append
        && std::fs::read_dir(&args.out).is_ok_and(|mut entries| entries.next().is_some())
    {
        bail!(
            "--out {} is not empty: pass --append to add tasks to the dataset there, or choose another folder",
            args.out.display()
        );
    }
    if !(8..=1024).contains(&args.image_size) {
        bail!("--image-size {} outside 8..=1024", args.image_size);
    }
    let mut sim = SimConfig::metaworld();
    sim.image_size = [args.image_size, args.image_size];
    sim.cameras = if args.no_images {
        Vec::new()
    } else {
        args.cameras
            .split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    };
    let cfg = ExportConfig {
        tasks: task_list(&args.tasks)?,
        episodes_per_task: args.episodes_per_task,
        seed: args.seed,
        attempts_factor: 3,
        max_steps: args.max_steps,
        sim,
        out: args.out.clone(),
        append: args.append,
    };
    let bar = ProgressBar::new((cfg.tasks.len() * cfg.episodes_per_task) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} demos, eta {eta} {msg}",
        )
        .context("progress bar template")?
        .progress_chars("=> "),
    );
    let report = export_demos(&cfg, &mut |e| match e {
        ExportEvent::Attempt {
            task,
            recorded,
            success,
        } => {
            if success {
                bar.inc(1);
            }
            bar.set_message(format!("{task}: {recorded}/{}", cfg.episodes_per_task));
        }
        // `suspend` prints even when the bar is hidden (output not a terminal).
        ExportEvent::TaskDone(t) => bar.suspend(|| {
            println!(
                "{:<22} {:>3} demos {:>6} frames  length p99 {:>3} max {:>3}  expert success {:>5.1}% ({}/{})  {:>6.1} s",
                t.task,
                t.episodes,
                t.frames,
                t.length_quantile(0.99),
                t.length_quantile(1.0),
                100.0 * t.success_rate(),
                t.successes,
                t.attempts,
                t.seconds
            )
        }),
    })
    .with_context(|| format!("exporting demonstrations to {}", args.out.display()))?;
    bar.finish_and_clear();
    let s = &report.summary;
    if args.append {
        println!(
            "appended {} episodes, {} frames, {} new tasks to {}: now {} episodes, {} frames, {} tasks, {:.1} MB, in {:.1} s",
            s.added_episodes,
            s.added_frames,
            s.added_tasks,
            s.root.display(),
            s.episodes,
            s.frames,
            s.tasks,
            s.bytes as f64 / 1e6,
            report.seconds
        );
    } else {
        println!(
            "wrote {} episodes, {} frames, {} tasks, {:.1} MB to {} in {:.1} s",
            s.episodes,
            s.frames,
            s.tasks,
            s.bytes as f64 / 1e6,
            s.root.display(),
            report.seconds
        );
    }
    for t in report
        .tasks
        .iter()
        .filter(|t| t.episodes < cfg.episodes_per_task)
    {
        println!(
            "warning: {} has only {} of {} demos (expert succeeded {}/{})",
            t.task, t.episodes, cfg.episodes_per_task, t.successes, t.attempts
        );
    }
    Ok(())
}
