//! A continual-learning experiment: every (variant, seed) through the dataflow, then the report.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use indicatif::MultiProgress;
use stellar_data::Task;
use stellar_lerobot::LeRobotDataset;
use stellar_report::{
    ClMetrics, MetricSummary, SuccessMatrix, matrix_markdown, metrics_csv, metrics_markdown,
    plot_metric_bars, plot_run, write_csv,
};
use stellar_rerun::SinkTarget;
use stellar_sim::{SimClient, SimConfig};
use stellar_trainer::ContinualTrainer;

use crate::checkpoint::{Checkpointer, RunIdentity, restore_trainer, run_dir};
use crate::config::{StellarConfig, Variant};
use crate::dataflow::{
    AfterStage, Continuation, RunOutcome, StageResult, TaskEpisodes, run_continual_from,
    run_multitask,
};
use crate::learner_impl::{SimLearner, TaskRecord, say};
use crate::rerun_log::{RunLog, SharedRunLog, run_target, with_log};
use crate::setup::{
    data_spec, knowledge_config, multitask_schedule, policy_config, trainer_config,
};

/// What to run.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// A LeRobot dataset holding the tasks' demonstrations.
    pub dataset: PathBuf,
    /// Task names (or instructions) in learning order; all of the dataset's tasks when empty.
    pub tasks: Vec<String>,
    /// Variants to compare (same data, same network sizes).
    pub variants: Vec<Variant>,
    /// Seeds per variant.
    pub seeds: Vec<u64>,
    /// Timely worker threads.
    pub workers: usize,
    /// Report folder.
    pub out: PathBuf,
    /// Where each run is recorded for Rerun (a `.rrd` file or a live viewer); `None` records
    /// nothing. With several runs a file target becomes one file per run ([`run_target`]).
    pub rerun: Option<SinkTarget>,
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Variant.
    pub variant: Variant,
    /// Seed.
    pub seed: u64,
    /// Its success matrix.
    pub matrix: SuccessMatrix,
    /// Its metrics.
    pub metrics: ClMetrics,
    /// Per-task training records.
    pub records: Vec<TaskRecord>,
    /// Wall time of the run.
    pub seconds: f64,
}

/// The tasks to learn, in order, from the dataset's task table.
pub fn select_tasks(all: &[Task], wanted: &[String], dataset: &Path) -> anyhow::Result<Vec<Task>> {
    if wanted.is_empty() {
        return Ok(all.to_vec());
    }
    wanted
        .iter()
        .map(|w| {
            all.iter()
                .find(|t| t.name.as_deref() == Some(w.as_str()) || t.instruction == *w)
                .cloned()
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: unknown task `{w}` (the dataset has: {})",
                        dataset.display(),
                        all.iter()
                            .map(|t| t.name.clone().unwrap_or_else(|| t.instruction.clone()))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
        })
        .collect()
}

fn episodes_of(
    dataset: PathBuf,
) -> impl Fn(&Task, usize, usize) -> TaskEpisodes + Send + Sync + 'static {
    move |task: &Task, worker: usize, workers: usize| -> TaskEpisodes {
        let ds = match LeRobotDataset::open(&dataset) {
            Ok(ds) => ds,
            Err(e) => return Box::new(std::iter::once(Err(e.to_string()))),
        };
        let positions: Vec<usize> = ds
            .episodes()
            .iter()
            .enumerate()
            .filter(|(_, m)| m.tasks.contains(&task.instruction))
            .map(|(p, _)| p)
            .filter(|p| p % workers == worker)
            .collect();
        Box::new(
            positions
                .into_iter()
                .map(move |p| ds.read_episode(p).map_err(|e| e.to_string())),
        )
    }
}

/// The learner `stellar run` builds.
type RunLearner = SimLearner<stellar_policy::MiniLm, SimClient>;

/// After each task: the checkpoint of the learner's state and every row so far.
fn checkpoint_hook(checkpoints: Checkpointer) -> AfterStage<RunLearner> {
    Box::new(move |learner: &mut RunLearner, stages: &[StageResult]| {
        checkpoints.write(learner.trainer(), stages).map(|_| ())
    })
}

/// Runs one (variant, seed) and returns its success matrix. It checkpoints after every task
/// (see [`crate::checkpoint`]); with `resume` it continues from the last complete checkpoint
/// of the same run (from scratch when there is none). Records cover the tasks learned now.
pub fn run_one(
    cfg: &StellarConfig,
    exp: &Experiment,
    tasks: &[Task],
    bars: &MultiProgress,
    resume: bool,
    rerun: Option<&SinkTarget>,
) -> anyhow::Result<RunResult> {
    let started = Instant::now();
    if cfg.train.torch_threads > 0 {
        tch::set_num_threads(cfg.train.torch_threads as i32);
    }
    let ds = LeRobotDataset::open(&exp.dataset)?;
    let data = data_spec(ds.spec())?;
    let cameras: Vec<String> = data.cameras.iter().map(|c| c.name.clone()).collect();
    let image_size = data
        .cameras
        .first()
        .map_or([64, 64], |c| [c.height as usize, c.width as usize]);
    let policy_cfg = policy_config(cfg, data);
    let knowledge_cfg = knowledge_config(cfg);
    // The multitask bound trains once on every task pooled, as long as the continual run.
    let multitask = cfg.variant == Variant::Multitask;
    let trainer_cfg = if multitask {
        multitask_schedule(trainer_config(cfg), tasks.len())
    } else {
        trainer_config(cfg)
    };
    let (episodes, max_steps) = (cfg.eval.episodes_per_task, cfg.eval.max_steps);
    let label = format!("{} s{}", cfg.variant.label(), cfg.seed);
    let records = Arc::new(Mutex::new(Vec::new()));
    let checkpoints = Checkpointer::new(
        run_dir(&exp.out, cfg.variant.slug(), cfg.seed),
        RunIdentity::new(cfg, &exp.dataset, tasks)?,
        tasks.to_vec(),
    );
    let resume_from = if resume { checkpoints.latest()? } else { None };
    if resume {
        let line = match &resume_from {
            Some(r) => format!(
                "{label}: resuming from {} ({} of {} tasks done)",
                r.dir.display(),
                r.stages.len(),
                tasks.len()
            ),
            None => format!(
                "{label}: no checkpoint in {}, starting from the first task",
                checkpoints.dir().display()
            ),
        };
        say(bars, line);
    }
    let resume_dir = resume_from.as_ref().map(|r| r.dir.clone());
    let run_log = open_run_log(rerun, &label, tasks, trainer_cfg.steps_per_task, bars);
    // A resumed run's recording starts with the rows of R its checkpoint holds.
    for stage in resume_from.iter().flat_map(|r| &r.stages) {
        with_log(run_log.as_ref(), bars, |log| log.evaluation(&stage.row));
    }
    let run_log_l = run_log.clone();
    let (bars_l, records_l, label_l) = (bars.clone(), Arc::clone(&records), label.clone());
    let make_learner = move || -> anyhow::Result<_> {
        let text = stellar_policy::MiniLm::from_dir(
            &stellar_policy::text::minilm_model_dir()?,
            tch::Device::Cpu,
        )?;
        let mut trainer = ContinualTrainer::new(
            policy_cfg.clone(),
            knowledge_cfg.clone(),
            text,
            trainer_cfg.clone(),
        )?;
        if let Some(dir) = &resume_dir {
            restore_trainer(&mut trainer, dir)?;
        }
        let mut sim = SimConfig::metaworld();
        sim.cameras = cameras.clone();
        sim.image_size = image_size;
        let env = SimClient::spawn(&sim)?;
        Ok(SimLearner::new(
            trainer,
            env,
            episodes,
            max_steps,
            bars_l.clone(),
            label_l.clone(),
            Arc::clone(&records_l),
        )
        .with_rerun(run_log_l.clone()))
    };
    let done = resume_from.map(|r| r.stages).unwrap_or_default();
    let outcome = if multitask {
        // One pooled stage; not checkpointed (there is no task boundary to resume at).
        run_multitask(
            tasks.to_vec(),
            cfg.model.chunk,
            exp.workers,
            episodes_of(exp.dataset.clone()),
            make_learner,
        )?
    } else if done.len() == tasks.len() {
        // Every task is in the checkpoint: nothing to learn, R comes from it.
        RunOutcome {
            stages: done,
            skipped: Vec::new(),
        }
    } else {
        run_continual_from(
            tasks.to_vec(),
            cfg.model.chunk,
            exp.workers,
            episodes_of(exp.dataset.clone()),
            make_learner,
            Continuation {
                done,
                after_stage: Some(checkpoint_hook(checkpoints)),
            },
        )?
    };
    close_run_log(run_log, bars);
    for skipped in &outcome.skipped {
        say(bars, format!("skipped a malformed episode: {skipped}"));
    }
    let names: Vec<String> = tasks
        .iter()
        .map(|t| t.name.clone().unwrap_or_else(|| t.instruction.clone()))
        .collect();
    let rows = outcome
        .stages
        .iter()
        .map(|s| {
            let mut row: Vec<Option<f64>> = s.row.iter().copied().map(Some).collect();
            row.resize(names.len(), None);
            row
        })
        .collect();
    let matrix = if multitask {
        let row = match outcome.stages.as_slice() {
            [one] => one.row.clone(),
            other => anyhow::bail!(
                "{label}: the multitask run produced {} stages, expected one",
                other.len()
            ),
        };
        SuccessMatrix::joint(names, row, &label)?
    } else {
        SuccessMatrix::new(names, rows, &label)?
    };
    let metrics = ClMetrics::from_matrix(&matrix);
    let records = std::mem::take(
        &mut *records
            .lock()
            .map_err(|_| anyhow::anyhow!("records poisoned"))?,
    );
    Ok(RunResult {
        variant: cfg.variant,
        seed: cfg.seed,
        matrix,
        metrics,
        records,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Opens the run's recording; a target that cannot be opened is reported and the run goes on
/// without it (Rerun is a view of the experiment, not its result).
fn open_run_log(
    target: Option<&SinkTarget>,
    label: &str,
    tasks: &[Task],
    steps_per_task: usize,
    bars: &MultiProgress,
) -> Option<SharedRunLog> {
    let target = target?;
    if !target.reachable(std::time::Duration::from_secs(2)) {
        say(
            bars,
            format!(
                "{label}: no Rerun viewer is listening at {target} (start one with `rerun`); \
                 logging anyway, the run does not wait for it"
            ),
        );
    }
    match RunLog::open(target, label, tasks, steps_per_task) {
        Ok(log) => {
            say(bars, format!("{label}: recording to {target}"));
            Some(Arc::new(Mutex::new(log)))
        }
        Err(e) => {
            say(
                bars,
                format!("{label}: {e}; running without a Rerun recording"),
            );
            None
        }
    }
}

/// Flushes and closes the run's recording; a failure (a viewer that went away) only warns.
fn close_run_log(log: Option<SharedRunLog>, bars: &MultiProgress) {
    let Some(log) = log else { return };
    let closed = match log.lock() {
        Ok(mut log) => log.close(),
        Err(_) => return,
    };
    if let Err(e) = closed {
        say(bars, format!("closing the Rerun recording: {e}"));
    }
}

/// Runs every (variant, seed), writes the report folder and returns the results.
pub fn run_experiment(base: &StellarConfig, exp: &Experiment) -> anyhow::Result<Vec<RunResult>> {
    run_experiment_with(base, exp, false)
}

/// [`run_experiment`]; with `resume`, every (variant, seed) continues from its last complete
/// checkpoint under `<out>/checkpoints/` (a finished one is not run again).
pub fn run_experiment_with(
    base: &StellarConfig,
    exp: &Experiment,
    resume: bool,
) -> anyhow::Result<Vec<RunResult>> {
    let ds = LeRobotDataset::open(&exp.dataset)?;
    let tasks = select_tasks(&ds.spec().tasks, &exp.tasks, &exp.dataset)?;
    drop(ds);
    std::fs::create_dir_all(&exp.out)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", exp.out.display()))?;
    let bars = MultiProgress::new();
    let mut results = Vec::new();
    for &variant in &exp.variants {
        for &seed in &exp.seeds {
            let mut cfg = base.clone();
            cfg.variant = variant;
            cfg.seed = seed;
            let several = exp.variants.len() * exp.seeds.len() > 1;
            let target = exp
                .rerun
                .as_ref()
                .map(|t| run_target(t, variant.slug(), seed, several));
            let result = run_one(&cfg, exp, &tasks, &bars, resume, target.as_ref())?;
            let stem = format!("R_{}_seed{seed}", variant.slug());
            write_csv(&result.matrix, &exp.out.join(format!("{stem}.csv")))?;
            plot_run(
                &result.matrix,
                variant.label(),
                &format!("seed {seed}"),
                &exp.out,
                &stem,
            )?;
            results.push(result);
        }
    }
    let table = summary_rows(&results);
    std::fs::write(
        exp.out.join("metrics.md"),
        report_markdown(&results, &table),
    )?;
    std::fs::write(exp.out.join("metrics.csv"), metrics_csv(&table))?;
    plot_metric_bars(
        &table,
        "metrics: mean ± std over seeds",
        &exp.out.join("metrics.png"),
    )?;
    Ok(results)
}

/// One metrics row per variant (mean and std over its seeds).
pub fn summary_rows(results: &[RunResult]) -> Vec<(String, MetricSummary)> {
    let mut variants: Vec<Variant> = Vec::new();
    for r in results {
        if !variants.contains(&r.variant) {
            variants.push(r.variant);
        }
    }
    variants
        .into_iter()
        .filter_map(|v| {
            let m: Vec<ClMetrics> = results
                .iter()
                .filter(|r| r.variant == v)
                .map(|r| r.metrics)
                .collect();
            MetricSummary::over_seeds(&m).map(|s| (v.label().to_string(), s))
        })
        .collect()
}

/// The report: every success matrix and the metrics table.
pub fn report_markdown(results: &[RunResult], table: &[(String, MetricSummary)]) -> String {
    let mut out = String::from("# Stellar continual-learning report\n\n## Metrics\n\n");
    out.push_str(&metrics_markdown(table));
    if results.iter().any(|r| r.matrix.is_joint()) {
        out.push_str(
            "\nMultitask is the upper bound, not a continual run: one model trained on all tasks \
             at once (steps_per_task x M steps), evaluated once on every task. FWT and NBT are \
             undefined for it (n/a); AUC = Final SR.\n",
        );
    }
    out.push_str("\n## Success matrices (%)\n\n");
    for r in results {
        out.push_str(&format!(
            "### {} (seed {}, {:.0} s)\n\n{}\n",
            r.variant.label(),
            r.seed,
            r.seconds,
            matrix_markdown(&r.matrix)
        ));
    }
    out.push_str("\n## Time\n\n");
    out.push_str(&timing_markdown(results));
    out
}

/// Wall time per run: training, the knowledge-space updates within it (and their share of
/// training, the paper's 1.5 %), evaluation, and the whole run.
pub fn timing_markdown(results: &[RunResult]) -> String {
    let mut out = String::from(
        "| Method | Seed | Train (s) | Knowledge updates (s) | Share of training | Eval (s) | Run (s) |\n|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let train: f64 = r
            .records
            .iter()
            .map(|t| t.log.train_time.as_secs_f64())
            .sum();
        let know: f64 = r
            .records
            .iter()
            .map(|t| t.log.knowledge_time.as_secs_f64())
            .sum();
        let eval: f64 = r.records.iter().map(|t| t.eval_time.as_secs_f64()).sum();
        let share = if train > 0.0 {
            format!("{:.2} %", 100.0 * know / train)
        } else {
            "-".into()
        };
        out.push_str(&format!(
            "| {} | {} | {train:.0} | {know:.1} | {share} | {eval:.0} | {:.0} |\n",
            r.variant.label(),
            r.seed,
            r.seconds
        ));
    }
    out
}
