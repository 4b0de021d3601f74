//! A continual-learning experiment: every (variant, seed) through the dataflow, then the report.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use indicatif::MultiProgress;
use stellar_data::Task;
use stellar_eval::{EvalMode, OfflineScorer, Scorer, SimScorer};
use stellar_knowledge::{KnowledgeConfig, SpaceKind};
use stellar_lerobot::LeRobotDataset;
use stellar_policy::PolicyConfig;
use stellar_report::{
    ClMetrics, Comparison, LossLog, Measure, MetricIntervals, MetricSummary, RunSamples,
    SuccessMatrix, bootstrap_metrics, compare, differences_markdown, matrix_markdown,
    metric_bars_title, metrics_csv, metrics_markdown, plot_losses, plot_metric_bars, plot_run,
    read_losses, write_csv,
};
use stellar_rerun::SinkTarget;
use stellar_sim::{SimBackend, SimClient};
use stellar_trainer::{TaskDone, TaskLog, TrainerConfig, space_kind};

use crate::checkpoint::{Checkpointer, Resume, RunIdentity, run_dir};
use crate::cluster::Cluster;
use crate::config::{StellarConfig, Variant};
use crate::dataflow::{RunOutcome, RunSpec, ScorerFactory, StageResult, run_continual};
use crate::feed::{DatasetTasks, FollowDataset, PooledTasks, held_out_episodes, task_split};
use crate::rerun_log::{INSPECTED_SAMPLES, RunLog, SharedRunLog, run_target, with_log};
use crate::setup::{
    data_spec, knowledge_config, multitask_schedule, policy_config, trainer_config,
};
use crate::sinks::{Progress, Sinks, say};

/// The resolved configuration a run writes into its report folder (what `stellar continue`
/// reads back).
pub const CONFIG_FILE: &str = "config.toml";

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
    /// Timely worker threads (in each process of the cluster).
    pub workers: usize,
    /// The timely cluster this process belongs to (one process by default).
    pub cluster: Cluster,
    /// Report folder.
    pub out: PathBuf,
    /// Where each run is recorded for Rerun (a `.rrd` file or a live viewer); `None` records
    /// nothing. With several runs a file target becomes one file per run ([`run_target`]).
    pub rerun: Option<SinkTarget>,
    /// Follow the dataset as an open stream (`--follow`): `Some(N)` completes a task after N
    /// episodes (`Some(None)`: only closing records complete tasks).
    pub follow: Option<Option<usize>>,
    /// Where the configuration came from (for error messages).
    pub config_origin: String,
    /// Set (by SIGINT / SIGTERM) to stop after the last complete checkpoint.
    pub stop: Arc<std::sync::atomic::AtomicBool>,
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
    /// The per-episode values behind each cell of it.
    pub samples: RunSamples,
    /// Its metrics.
    pub metrics: ClMetrics,
    /// Per-task training records.
    pub records: Vec<TaskRecord>,
    /// Wall time of the run.
    pub seconds: f64,
    /// Why `--eval auto` evaluated offline (the tasks no simulator knows), when it did.
    pub eval_note: Option<String>,
}

/// Whether `wanted` (a name or an instruction) means `task` through a simulator's task table:
/// a Meta-World environment's name or instruction, or a LIBERO task's name or either wording
/// of its instruction, naming the same simulator task as `task` does. So a dataset that kept
/// only instructions (exported or imported before names were stored) takes names too.
fn means_by_simulator(task: &Task, wanted: &str) -> bool {
    let metaworld = stellar_sim::metaworld_by_text(wanted)
        .is_some_and(|(n, _)| stellar_sim::metaworld_name(task) == Some(n));
    metaworld
        || stellar_sim::resolve_libero(wanted)
            .is_some_and(|l| stellar_sim::libero_task(task).is_some_and(|t| t.name == l.name))
}

/// The tasks to learn, in order, from the dataset's task table: each of `wanted` is a task's
/// name or instruction, or names the same simulator task as one ([`means_by_simulator`]).
pub fn select_tasks(all: &[Task], wanted: &[String], dataset: &Path) -> anyhow::Result<Vec<Task>> {
    if wanted.is_empty() {
        return Ok(all.to_vec());
    }
    wanted
        .iter()
        .map(|w| {
            let exact = all
                .iter()
                .find(|t| t.name.as_deref() == Some(w.as_str()) || t.instruction == *w);
            let through_simulator = || {
                let mut found = all.iter().filter(|t| means_by_simulator(t, w));
                match (found.next(), found.next()) {
                    (Some(one), None) => Some(one),
                    _ => None,
                }
            };
            exact.or_else(through_simulator).cloned().ok_or_else(|| {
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

/// What the learner records per task, for reports and Rerun.
#[derive(Debug, Clone)]
pub struct TaskRecord {
    /// The task.
    pub task: Task,
    /// The trainer's log of it.
    pub log: TaskLog,
    /// Evaluation wall time after it.
    pub eval_time: std::time::Duration,
}

impl TaskRecord {
    /// The record of a task this run learned.
    fn of(d: TaskDone) -> Self {
        Self {
            task: d.task,
            log: d.log,
            eval_time: d.row.took,
        }
    }
}

/// Where a run starts and what it reads.
#[derive(Debug, Clone)]
pub enum Start {
    /// From scratch.
    Fresh,
    /// From the last complete checkpoint of the same run, when there is one (`--resume`).
    Resume,
    /// From the last checkpoint of `from` (another run's checkpoint folder), learning the
    /// tasks it has not seen (`stellar continue`).
    Continue(PathBuf),
}

/// Waits (polling once a second) until `dataset` can be opened: an open stream may start
/// before its first task is written. None when `stop` is set first; an error when the dataset
/// is there (its `meta/info.json` exists) but cannot be read.
fn wait_for_dataset(
    dataset: &Path,
    stop: &std::sync::atomic::AtomicBool,
    bars: &MultiProgress,
) -> anyhow::Result<Option<LeRobotDataset>> {
    let mut said = false;
    loop {
        match LeRobotDataset::open(dataset) {
            Ok(ds) => return Ok(Some(ds)),
            Err(e) if dataset.join("meta").join("info.json").is_file() => return Err(e.into()),
            Err(_) => {}
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Ok(None);
        }
        if !said {
            say(
                bars,
                format!("waiting for the first task in {}", dataset.display()),
            );
            said = true;
        }
        std::thread::sleep(std::time::Duration::from_secs(1));
    }
}

/// Runs one (variant, seed) and returns its success matrix (None when it learned nothing: a
/// followed stream stopped before its first task). It checkpoints after every task
/// (see [`crate::checkpoint`]); `start` says where it begins. With `follow`, the tasks come
/// from an open stream over the dataset ([`FollowDataset`]) instead of its task table. The
/// records cover the tasks learned now.
pub fn run_one(
    cfg: &StellarConfig,
    exp: &Experiment,
    tasks: &[Task],
    bars: &MultiProgress,
    start: &Start,
    rerun: Option<&SinkTarget>,
) -> anyhow::Result<Option<RunResult>> {
    let started = Instant::now();
    let Some(setup) = RunSetup::prepare(cfg, exp, tasks, bars)? else {
        return Ok(None);
    };
    let identity = if exp.follow.is_some() {
        RunIdentity::stream(cfg, &exp.dataset)?
    } else {
        RunIdentity::new(cfg, &exp.dataset, tasks)?
    };
    // An open stream decides `--eval auto` on the tasks there once the dataset exists.
    let decided_on = if exp.follow.is_some() {
        &setup.known_tasks
    } else {
        tasks
    };
    let eval = EvalChoice::decide(cfg, exp, decided_on)?;
    let checkpoints = Checkpointer::new(
        run_dir(&exp.out, cfg.variant.slug(), cfg.seed),
        identity,
        // An open stream's learned tasks are the dataset's first ones, all there by now.
        if exp.follow.is_some() {
            setup.known_tasks.clone()
        } else {
            tasks.to_vec()
        },
    )
    .with_measure(eval.measure);
    let lead = exp.cluster.leads();
    let resume_from = resume_point(start, &checkpoints, lead)?;
    say_start(
        bars,
        &setup.label,
        exp,
        start,
        resume_from.as_ref(),
        tasks,
        &checkpoints,
    );
    let steps_per_task = setup.trainer.schedule.steps_per_task;
    let run_log = open_recording(
        rerun.filter(|_| lead),
        &setup.label,
        tasks,
        steps_per_task,
        eval.measure,
        resume_from.as_ref(),
        bars,
    );
    let done = resume_from
        .as_ref()
        .map(|r| r.stages.clone())
        .unwrap_or_default();
    let holdout = (eval.mode == EvalMode::Offline).then_some(cfg.eval.holdout);
    check_holdout(exp, tasks, holdout)?;
    let backend = sim_backend(decided_on);
    let scorer = scorer_factory(cfg, exp, &setup, &eval, backend, decided_on, lead);
    if lead {
        say(bars, eval.line(&setup.label, backend));
    }
    let loss_log = exp.out.join(format!(
        "losses_{}_seed{}.csv",
        cfg.variant.slug(),
        cfg.seed
    ));
    let losses = if lead {
        Some(Mutex::new(open_loss_log(
            &loss_log,
            start,
            resume_from.as_ref(),
        )?))
    } else {
        None
    };
    let multitask = setup.multitask;
    let spec = Arc::new(RunSpec {
        chunk: cfg.model.chunk as usize,
        policy: setup.policy,
        knowledge: setup.knowledge,
        space: setup.space,
        trainer: setup.trainer,
        evaluate_on: multitask.then(|| tasks.to_vec()),
        restore: resume_from,
        inspect: if run_log.is_some() {
            INSPECTED_SAMPLES
        } else {
            0
        },
        text: Box::new(|| {
            Ok(stellar_policy::MiniLm::from_dir(
                &stellar_policy::text::minilm_model_dir()?,
                tch::Device::Cpu,
            )?)
        }),
        scorer,
        stop: Arc::clone(&exp.stop),
    });
    let sinks = Arc::new(Sinks {
        // The multitask bound has one pooled stage and no task boundary to resume at.
        checkpoints: (!multitask && lead).then_some(checkpoints),
        rerun: run_log.clone(),
        losses,
        progress: Progress {
            bars: bars.clone(),
            label: setup.label.clone(),
            steps_per_task,
            measure: eval.measure,
        },
    });
    let outcome = run_graph(spec, sinks, exp, tasks, multitask, holdout, done)?;
    close_run_log(run_log, bars);
    if lead {
        plot_loss_log(&loss_log, steps_per_task, &setup.label, bars);
    }
    if !lead {
        say(
            bars,
            format!("{}: process {} done", setup.label, exp.cluster.process),
        );
        return Ok(None);
    }
    report_outcome(&setup.label, exp, &outcome, bars)?;
    if outcome.stages.is_empty() {
        return Ok(None);
    }
    let learned = RunLearned::of(&outcome, exp, tasks, multitask, eval.measure, &setup.label)?;
    Ok(Some(RunResult {
        variant: cfg.variant,
        seed: cfg.seed,
        metrics: ClMetrics::from_matrix(&learned.matrix),
        matrix: learned.matrix,
        samples: learned.samples,
        records: outcome.done.into_iter().map(TaskRecord::of).collect(),
        seconds: started.elapsed().as_secs_f64(),
        eval_note: eval.note,
    }))
}

/// With offline evaluation of a fixed task list, every task must keep episodes to learn from:
/// refused now, naming the task.
fn check_holdout(exp: &Experiment, tasks: &[Task], holdout: Option<f64>) -> anyhow::Result<()> {
    if let Some(fraction) = holdout
        && exp.follow.is_none()
    {
        let ds = LeRobotDataset::open(&exp.dataset)?;
        for task in tasks {
            task_split(&ds, task, None, Some(fraction))?;
        }
    }
    Ok(())
}

/// What a run is built from once its dataset is open: the networks, the knowledge space and
/// the trainer's schedule for the dataset's layout and the variant.
struct RunSetup {
    /// Whether the variant is the multitask bound (every task pooled in one stage).
    multitask: bool,
    /// The dataset's tasks when it was opened (an open stream's so far).
    known_tasks: Vec<Task>,
    /// The dataset's cameras, by name (what the simulator renders).
    cameras: Vec<String>,
    /// Their height and width (64x64 without cameras).
    image_size: [usize; 2],
    policy: PolicyConfig,
    knowledge: KnowledgeConfig,
    trainer: TrainerConfig,
    space: Option<SpaceKind>,
    /// The run's label (`T-Stellar s0`).
    label: String,
}

impl RunSetup {
    /// Sets torch's threads, opens the dataset (waiting for an open stream's first task; None
    /// when stopped meanwhile) and derives the stages' configurations from it.
    fn prepare(
        cfg: &StellarConfig,
        exp: &Experiment,
        tasks: &[Task],
        bars: &MultiProgress,
    ) -> anyhow::Result<Option<Self>> {
        if cfg.train.torch_threads > 0 {
            tch::set_num_threads(cfg.train.torch_threads as i32);
        }
        let multitask = cfg.variant == Variant::Multitask;
        if multitask && exp.follow.is_some() {
            anyhow::bail!(
                "the multitask bound needs every task at once; it cannot follow an open stream \
                 (run it on the finished dataset without --follow)"
            );
        }
        let ds = if exp.follow.is_some() {
            match wait_for_dataset(&exp.dataset, &exp.stop, bars)? {
                Some(ds) => ds,
                None => return Ok(None),
            }
        } else {
            LeRobotDataset::open(&exp.dataset)?
        };
        let data = data_spec(ds.spec())?;
        let known_tasks = ds.spec().tasks.clone();
        drop(ds);
        let cameras: Vec<String> = data.cameras.iter().map(|c| c.name.clone()).collect();
        let image_size = data
            .cameras
            .first()
            .map_or([64, 64], |c| [c.height as usize, c.width as usize]);
        let policy = policy_config(cfg, data);
        let knowledge = knowledge_config(cfg);
        // The multitask bound trains once on every task pooled, as long as the continual run.
        let trainer = if multitask {
            multitask_schedule(trainer_config(cfg), tasks.len())
        } else {
            trainer_config(cfg)
        };
        let space = space_kind(policy.variant);
        trainer
            .schedule
            .validate(space.is_some())
            .map_err(|e| anyhow::anyhow!("{}: {e}", exp.config_origin))?;
        Ok(Some(Self {
            multitask,
            known_tasks,
            cameras,
            image_size,
            policy,
            knowledge,
            trainer,
            space,
            label: format!("{} s{}", cfg.variant.label(), cfg.seed),
        }))
    }
}

/// How a run is evaluated ([`evaluation`], `auto` resolved) and why `auto` went offline.
struct EvalChoice {
    mode: EvalMode,
    measure: Measure,
    /// Why `--eval auto` evaluated offline (the tasks no simulator knows), when it did.
    note: Option<String>,
}

impl EvalChoice {
    /// The evaluation of a run on `decided_on`; a cluster following an open stream must name
    /// its mode.
    fn decide(cfg: &StellarConfig, exp: &Experiment, decided_on: &[Task]) -> anyhow::Result<Self> {
        let (mode, measure) = evaluation(cfg, decided_on)
            .map_err(|e| anyhow::anyhow!("{}: {e}", exp.dataset.display()))?;
        let note = (cfg.eval.mode == EvalMode::Auto && mode == EvalMode::Offline)
            .then(|| stellar_sim::why_no_backend(decided_on))
            .flatten();
        if exp.follow.is_some() && exp.cluster.processes() > 1 && cfg.eval.mode == EvalMode::Auto {
            // `auto` looks at the tasks there when each process starts, which can differ.
            anyhow::bail!(
                "{}: a cluster following an open stream needs an explicit evaluation mode on \
                 every process (--eval sim, offline or none), not auto",
                exp.config_origin
            );
        }
        Ok(Self {
            mode,
            measure,
            note,
        })
    }

    /// The line a run prints about its evaluation.
    fn line(&self, label: &str, backend: SimBackend) -> String {
        let evaluated_in = if self.mode == EvalMode::Sim || self.mode == EvalMode::Auto {
            format!(", in {}", backend.name())
        } else {
            String::new()
        };
        format!(
            "{label}: evaluation: {} ({}{evaluated_in}){}",
            self.mode.slug(),
            self.measure.label(),
            self.note
                .as_ref()
                .map_or(String::new(), |n| format!(": {n}"))
        )
    }
}

/// The checkpoint a run starts from, as `start` says (a peer process starts wherever worker 0,
/// in process 0, says the stream starts: None).
fn resume_point(
    start: &Start,
    checkpoints: &Checkpointer,
    lead: bool,
) -> anyhow::Result<Option<Resume>> {
    Ok(match start {
        _ if !lead => None,
        Start::Fresh => None,
        Start::Resume => checkpoints.latest()?,
        Start::Continue(from) => Some(checkpoints.continue_from(from)?),
    })
}

/// Says where the run starts: a peer's role, the checkpoint it resumes or continues from, or
/// that there is none.
fn say_start(
    bars: &MultiProgress,
    label: &str,
    exp: &Experiment,
    start: &Start,
    resume_from: Option<&Resume>,
    tasks: &[Task],
    checkpoints: &Checkpointer,
) {
    match (start, resume_from) {
        _ if !exp.cluster.leads() => say(
            bars,
            format!(
                "{label}: process {} of {}: reading, encoding and summarising for process 0",
                exp.cluster.process,
                exp.cluster.processes()
            ),
        ),
        (Start::Fresh, _) => {}
        (Start::Resume, Some(r)) => say(
            bars,
            format!(
                "{label}: resuming from {} ({} of {} tasks done{})",
                r.dir.display(),
                r.stages.len(),
                tasks.len(),
                r.manifest
                    .in_task
                    .as_ref()
                    .map_or(String::new(), |t| format!(
                        ", inside task {} at step {}",
                        t.stage + 1,
                        t.progress.next_step
                    ))
            ),
        ),
        (Start::Continue(_), Some(r)) => say(
            bars,
            format!(
                "{label}: continuing from {} ({} task(s) done, {} to learn)",
                r.dir.display(),
                r.stages.len(),
                tasks.len().saturating_sub(r.stages.len())
            ),
        ),
        (_, None) => say(
            bars,
            format!(
                "{label}: no checkpoint in {}, starting from the first task",
                checkpoints.dir().display()
            ),
        ),
    }
}

/// Opens the run's Rerun recording ([`open_run_log`]) and replays into it the rows of R a
/// resumed run's checkpoint holds.
fn open_recording(
    target: Option<&SinkTarget>,
    label: &str,
    tasks: &[Task],
    steps_per_task: usize,
    measure: Measure,
    resume_from: Option<&Resume>,
    bars: &MultiProgress,
) -> Option<SharedRunLog> {
    let run_log = open_run_log(target, label, tasks, steps_per_task, bars);
    if let Some(log) = &run_log {
        log.lock()
            .unwrap_or_else(|p| p.into_inner())
            .set_measure(measure);
    }
    // A resumed run's recording starts with the rows of R its checkpoint holds.
    for stage in resume_from.iter().flat_map(|r| &r.stages) {
        with_log(run_log.as_ref(), bars, |log| log.evaluation(&stage.row));
    }
    run_log
}

/// The evaluate stage's scorer: closed loop in `backend` (each task asked for by the
/// simulator's name), offline on held-out episodes, or none (also on a peer process).
fn scorer_factory(
    cfg: &StellarConfig,
    exp: &Experiment,
    setup: &RunSetup,
    eval: &EvalChoice,
    backend: SimBackend,
    decided_on: &[Task],
    lead: bool,
) -> ScorerFactory {
    match eval.mode {
        // Evaluation runs on worker 0, in process 0.
        _ if !lead => Arc::new(|| None),
        EvalMode::Sim | EvalMode::Auto => {
            let names = Arc::new(SimTaskNames::new(backend, decided_on));
            let mut sim = backend.config();
            sim.cameras = setup.cameras.clone();
            sim.image_size = setup.image_size;
            let (episodes, spec, workers) = (
                cfg.eval.episodes_per_task,
                cfg.eval.rollout_spec(),
                cfg.eval.workers,
            );
            Arc::new(move || {
                let sim = sim.clone();
                let start = move || {
                    SimClient::spawn(&sim).map_err(|e| stellar_eval::Error::Policy {
                        task: "(starting the simulator)".into(),
                        message: format!("{e:#}"),
                    })
                };
                let scorer = SimScorer::new(start, episodes, spec, workers);
                Some(Box::new(NamedForSimulator {
                    inner: scorer,
                    names: names.clone(),
                }) as Box<dyn Scorer>)
            })
        }
        EvalMode::Offline => {
            let dataset = exp.dataset.clone();
            let limit = exp.follow.flatten();
            let fraction = cfg.eval.holdout;
            Arc::new(move || {
                let dataset = dataset.clone();
                let held_out = move |task: &Task| {
                    held_out_episodes(&dataset, task, limit, fraction).map_err(|e| format!("{e:#}"))
                };
                Some(Box::new(OfflineScorer::new(Box::new(held_out))) as Box<dyn Scorer>)
            })
        }
        EvalMode::None => Arc::new(|| None),
    }
}

/// The run's loss log at `path`: new, or (resumed or continued) the earlier rows up to the
/// checkpoint, so the later steps are taken again.
fn open_loss_log(
    path: &Path,
    start: &Start,
    resume_from: Option<&Resume>,
) -> anyhow::Result<LossLog> {
    let resume_at = resume_from.map(|r| {
        r.manifest
            .in_task
            .as_ref()
            .map_or((r.stages.len(), 0), |t| (t.stage, t.progress.next_step))
    });
    Ok(match (start, resume_at) {
        (_, None) => LossLog::create(path),
        // `from` is `run_dir(earlier out, ..)`: the earlier run's log is two levels up.
        (Start::Continue(from), Some(at)) => match from.parent().and_then(Path::parent) {
            Some(earlier) => LossLog::continue_from(
                &earlier.join(path.file_name().unwrap_or_default()),
                path,
                at,
            ),
            None => LossLog::create(path),
        },
        (_, Some(at)) => LossLog::resume(path, at),
    }?)
}

/// Runs the dataflow over the tasks: pooled (the multitask bound), followed (an open stream)
/// or the fixed list; a single process whose checkpoint holds every task only reports it.
fn run_graph(
    spec: Arc<RunSpec<stellar_policy::MiniLm>>,
    sinks: Arc<Sinks>,
    exp: &Experiment,
    tasks: &[Task],
    multitask: bool,
    holdout: Option<f64>,
    done: Vec<StageResult>,
) -> anyhow::Result<RunOutcome> {
    Ok(if multitask {
        let Some(first) = tasks.first() else {
            anyhow::bail!("the multitask bound needs at least one task");
        };
        let pooled = Task {
            index: first.index,
            instruction: format!("all {} tasks at once", tasks.len()),
            name: Some("multitask".into()),
        };
        let feed = PooledTasks {
            dataset: exp.dataset.clone(),
            tasks: tasks.to_vec(),
            pooled,
            holdout,
        };
        run_continual(spec, Arc::new(feed), sinks, exp.workers, &exp.cluster)?
    } else if let Some(n) = exp.follow {
        let feed = FollowDataset::new(exp.dataset.clone(), n).with_holdout(holdout);
        run_continual(spec, Arc::new(feed), sinks, exp.workers, &exp.cluster)?
    } else if done.len() == tasks.len() && exp.cluster.processes() == 1 {
        // Every task is in the checkpoint: nothing to learn, R comes from it. (A cluster still
        // starts, so that its peers learn that the stream is over.)
        RunOutcome {
            stages: done,
            ..RunOutcome::default()
        }
    } else {
        let feed = DatasetTasks {
            dataset: exp.dataset.clone(),
            tasks: tasks.to_vec(),
            holdout,
        };
        run_continual(spec, Arc::new(feed), sinks, exp.workers, &exp.cluster)?
    })
}

/// Says what process 0 learned of the run (where `memo_stats` came from, skipped episodes,
/// a stop before any task); its failure is the error.
fn report_outcome(
    label: &str,
    exp: &Experiment,
    outcome: &RunOutcome,
    bars: &MultiProgress,
) -> anyhow::Result<()> {
    if exp.cluster.processes() > 1 || exp.workers > 1 {
        say(bars, summarized_line(label, outcome, exp.workers));
    }
    for skipped in &outcome.skipped {
        say(
            bars,
            format!(
                "skipped malformed episode {} of task {}: {}",
                skipped.episode, skipped.task, skipped.reason
            ),
        );
    }
    if outcome.stages.is_empty() && outcome.failure.is_none() {
        say(
            bars,
            format!("{label}: stopped before any task was learned"),
        );
        return Ok(());
    }
    if let Some(failure) = &outcome.failure {
        anyhow::bail!(
            "{label}: the run stopped after {} learned task(s): {failure}",
            outcome.stages.len()
        );
    }
    Ok(())
}

/// What a run learned: its matrix R and the per-episode values behind it.
struct RunLearned {
    matrix: SuccessMatrix,
    samples: RunSamples,
}

impl RunLearned {
    /// R from the outcome's stages (one joint row for the multitask bound), over the tasks
    /// learned (those that arrived, with an open stream).
    fn of(
        outcome: &RunOutcome,
        exp: &Experiment,
        tasks: &[Task],
        multitask: bool,
        measure: Measure,
        label: &str,
    ) -> anyhow::Result<Self> {
        let learned: Vec<Task> = if exp.follow.is_some() {
            outcome.stages.iter().map(|s| s.task.clone()).collect()
        } else {
            tasks.to_vec()
        };
        let names: Vec<String> = learned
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
            SuccessMatrix::joint_with_measure(names, row, measure, label)?
        } else {
            SuccessMatrix::with_measure(names, rows, measure, label)?
        };
        let samples = RunSamples {
            measure,
            tasks: matrix.tasks().to_vec(),
            samples: outcome
                .stages
                .iter()
                .map(|s| {
                    let mut row = s.samples.clone();
                    row.resize(matrix.tasks().len(), Vec::new());
                    row
                })
                .collect(),
            joint: matrix.is_joint(),
        };
        Ok(Self { matrix, samples })
    }
}

/// How a run of `cfg` on `tasks` is evaluated, `auto` resolved: closed loop when a simulator
/// backend knows every task ([`SimBackend::for_tasks`]: Meta-World by environment name or by
/// the instruction it gives the task, `datasets/sim/python/metaworld_tasks.json`; else LIBERO
/// by task name or either wording of its instruction, `datasets/sim/python/libero_tasks.json`),
/// else offline on held-out episodes ([`stellar_sim::why_no_backend`] says why, and the run
/// prints it); and what R then measures. `sim` on tasks no one simulator knows is an error
/// naming them. An open stream (`--follow`) decides on the tasks there at its start (none yet:
/// `sim` is Meta-World's).
pub fn evaluation(cfg: &StellarConfig, tasks: &[Task]) -> anyhow::Result<(EvalMode, Measure)> {
    let mode = match cfg.eval.mode {
        EvalMode::Auto => {
            if SimBackend::for_tasks(tasks).is_some() {
                EvalMode::Sim
            } else {
                EvalMode::Offline
            }
        }
        EvalMode::Sim => {
            if let Some(why) = stellar_sim::why_no_backend(tasks) {
                anyhow::bail!(
                    "--eval sim: {why}; evaluate offline (--eval offline) or give tasks one \
                     simulator knows by name or instruction"
                );
            }
            EvalMode::Sim
        }
        m => m,
    };
    let measure = match mode {
        EvalMode::Sim | EvalMode::Auto => Measure::SuccessRate,
        EvalMode::Offline => Measure::ActionError,
        EvalMode::None => Measure::NotEvaluated,
    };
    Ok((mode, measure))
}

/// The simulator that evaluates a run on `tasks` closed loop: the backend that knows every
/// task, else Meta-World (an open stream with no task yet).
pub fn sim_backend(tasks: &[Task]) -> SimBackend {
    SimBackend::for_tasks(tasks).unwrap_or(SimBackend::MetaWorld)
}

/// The simulator's name for each task of a run (LIBERO's `<suite>/<task>` for a task known by
/// its BDDL file's wording, Meta-World's environment for one known by its instruction), so a
/// reset asks for exactly the task the run decided on.
#[derive(Debug)]
pub struct SimTaskNames {
    backend: SimBackend,
    known: Vec<(Task, String)>,
}

impl SimTaskNames {
    /// The names `backend` gives `tasks` (those it knows).
    pub fn new(backend: SimBackend, tasks: &[Task]) -> Self {
        Self {
            backend,
            known: tasks
                .iter()
                .filter_map(|t| backend.task_name(t).map(|n| (t.clone(), n)))
                .collect(),
        }
    }

    /// `task` with its simulator name (unchanged when the simulator does not know it: its
    /// reset then fails naming it).
    pub fn named(&self, task: &Task) -> Task {
        let name = self
            .known
            .iter()
            .find(|(t, _)| t == task)
            .map(|(_, n)| n.clone())
            .or_else(|| self.backend.task_name(task));
        Task {
            name: name.or_else(|| task.name.clone()),
            ..task.clone()
        }
    }
}

/// A closed-loop scorer that asks the simulator for each task by the simulator's own name
/// ([`SimTaskNames`]); the policy sees the same instruction and index.
struct NamedForSimulator<S> {
    inner: S,
    names: Arc<SimTaskNames>,
}

impl<S: Scorer> Scorer for NamedForSimulator<S> {
    fn score(
        &mut self,
        policy: &mut dyn stellar_eval::ChunkPolicy,
        task: &Task,
    ) -> stellar_eval::Result<stellar_eval::Score> {
        self.inner.score(policy, &self.names.named(task))
    }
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

/// Where `memo_stats`'s statistics came from: slices and points per process and worker.
fn summarized_line(label: &str, outcome: &RunOutcome, threads: usize) -> String {
    let mut by_process: std::collections::BTreeMap<usize, (u64, u64)> = Default::default();
    for s in outcome.summarized.values() {
        let e = by_process
            .entry(Cluster::process_of(s.worker, threads))
            .or_default();
        e.0 += s.slices;
        e.1 += s.points;
    }
    let processes: Vec<String> = by_process
        .iter()
        .map(|(p, (slices, points))| format!("process {p}: {slices} slices ({points} points)"))
        .collect();
    let workers: Vec<String> = outcome
        .summarized
        .values()
        .map(|s| format!("w{} {}", s.worker, s.slices))
        .collect();
    format!(
        "{label}: memo_stats summaries from {}; by worker: {}",
        processes.join(", "),
        workers.join(", ")
    )
}

/// Flushes and closes the run's recording; a failure (a viewer that went away) only warns.
/// Draws the loss log at `csv` as a PNG beside it; a log that cannot be drawn is said, not an
/// error (the run's results stand).
fn plot_loss_log(csv: &Path, steps_per_task: usize, label: &str, bars: &MultiProgress) {
    let drawn = read_losses(csv).and_then(|rows| {
        plot_losses(
            &rows,
            steps_per_task,
            &format!("{label}: training loss"),
            &csv.with_extension("png"),
        )
    });
    if let Err(e) = drawn {
        say(bars, format!("{label}: no loss curves: {e}"));
    }
}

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
    run_experiment_with(base, exp, &Start::Fresh)
}

/// [`run_experiment`] starting every (variant, seed) as `start` says: with
/// [`Start::Resume`] each continues from its last complete checkpoint under
/// `<out>/checkpoints/` (a finished one is not run again); with [`Start::Continue`] from the
/// checkpoints of another run's folder, learning the tasks it has not seen.
pub fn run_experiment_with(
    base: &StellarConfig,
    exp: &Experiment,
    start: &Start,
) -> anyhow::Result<Vec<RunResult>> {
    // Process 0 alone writes the report folder; a peer only reads the dataset.
    let _lock = if exp.cluster.leads() {
        std::fs::create_dir_all(&exp.out)
            .map_err(|e| anyhow::anyhow!("creating {}: {e}", exp.out.display()))?;
        let lock = crate::lock::OutLock::acquire(&exp.out)?;
        let config_text = base.to_toml();
        crate::lock::write_atomic(&exp.out.join(CONFIG_FILE), |p| {
            Ok(std::fs::write(p, &config_text)?)
        })?;
        Some(lock)
    } else {
        None
    };
    let tasks = if exp.follow.is_some() {
        // An open stream: the tasks are whatever arrives (the dataset may not exist yet).
        match LeRobotDataset::open(&exp.dataset) {
            Ok(ds) => ds.spec().tasks.clone(),
            Err(_) => Vec::new(),
        }
    } else {
        let ds = LeRobotDataset::open(&exp.dataset)?;
        select_tasks(&ds.spec().tasks, &exp.tasks, &exp.dataset)?
    };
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
            let start = match start {
                Start::Continue(from) => Start::Continue(run_dir(from, variant.slug(), seed)),
                other => other.clone(),
            };
            let Some(result) = run_one(&cfg, exp, &tasks, &bars, &start, target.as_ref())? else {
                continue;
            };
            let stem = format!("R_{}_seed{seed}", variant.slug());
            crate::lock::write_atomic(&exp.out.join(format!("{stem}.csv")), |p| {
                Ok(write_csv(&result.matrix, p)?)
            })?;
            crate::lock::write_atomic(&exp.out.join(format!("{stem}.samples.json")), |p| {
                Ok(result.samples.write(p)?)
            })?;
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
    if results.is_empty() {
        // Stopped (or an open stream ended) before any task was learned: nothing to report.
        return Ok(results);
    }
    let table = summary_rows(&results);
    let md = report_markdown(&results, &table);
    crate::lock::write_atomic(&exp.out.join("metrics.md"), |p| Ok(std::fs::write(p, &md)?))?;
    let csv = metrics_csv(&table);
    crate::lock::write_atomic(&exp.out.join("metrics.csv"), |p| {
        Ok(std::fs::write(p, &csv)?)
    })?;
    plot_metric_bars(
        &table,
        metric_bars_title(&table),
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
            let runs: Vec<&RunResult> = results.iter().filter(|r| r.variant == v).collect();
            let m: Vec<ClMetrics> = runs.iter().map(|r| r.metrics).collect();
            let mut summary = MetricSummary::over_seeds(&m)?;
            summary.ci = intervals(&runs.iter().map(|r| r.samples.clone()).collect::<Vec<_>>());
            Some((v.label().to_string(), summary))
        })
        .collect()
}

/// Bootstrap draws behind every interval of a report.
pub const BOOTSTRAP_DRAWS: usize = 2000;

/// Whether every evaluated cell of `runs` has its per-episode values (not so for checkpoints
/// written before they were kept, or a run that was not evaluated).
fn sampled(runs: &[RunSamples]) -> bool {
    !runs.is_empty()
        && runs.iter().all(|r| {
            r.measure != Measure::NotEvaluated
                && r.matrix()
                    .is_ok_and(|m| m.rows().iter().flatten().flatten().count() > 0)
        })
}

/// The 95% intervals of a method's metrics over its seeds' runs, when their samples are known.
pub fn intervals(runs: &[RunSamples]) -> Option<MetricIntervals> {
    sampled(runs)
        .then(|| bootstrap_metrics(runs, BOOTSTRAP_DRAWS, 0).ok())
        .flatten()
}

/// Paired differences between every two methods of `groups` (name, runs by seed) that were
/// evaluated on the same seeds and episodes.
pub fn pairwise(groups: &[(String, Vec<RunSamples>)]) -> Vec<(String, String, Comparison)> {
    let mut out = Vec::new();
    for (i, (a, ra)) in groups.iter().enumerate() {
        for (b, rb) in groups.iter().skip(i + 1) {
            if sampled(ra)
                && sampled(rb)
                && !ra.iter().chain(rb).any(|r| r.joint)
                && let Ok(d) = compare(ra, rb, BOOTSTRAP_DRAWS, 0)
            {
                out.push((a.clone(), b.clone(), d));
            }
        }
    }
    out
}

/// The report: every success matrix and the metrics table.
pub fn report_markdown(results: &[RunResult], table: &[(String, MetricSummary)]) -> String {
    let mut out = String::from("# Stellar continual-learning report\n\n## Metrics\n\n");
    let measure = results
        .first()
        .map_or(Measure::SuccessRate, |r| r.matrix.measure());
    match measure {
        Measure::SuccessRate => {}
        Measure::ActionError => out.push_str(
            "R holds offline action errors (mean squared error of the policy's chunks on each \
             task's held-out episodes; lower is better). In place of the success metrics: the \
             error on each task right after learning it (in place of FWT), the mean rise of \
             error after later tasks (forgetting, in place of NBT; positive: forgotten), the \
             mean error over each task's curve (in place of AUC) and the final mean error (in \
             place of Final SR), all in the cells' unit.\n\n",
        ),
        Measure::NotEvaluated => out.push_str("Not evaluated (`--eval none`).\n\n"),
    }
    if let Some(note) = results.iter().find_map(|r| r.eval_note.as_deref()) {
        out.push_str(&format!(
            "Evaluated offline, not in a simulator (`--eval auto`): {note}.\n\n"
        ));
    }
    out.push_str(&metrics_markdown(table));
    let mut groups: Vec<(String, Vec<RunSamples>)> = Vec::new();
    for r in results {
        let name = r.variant.label().to_string();
        match groups.iter_mut().find(|(n, _)| *n == name) {
            Some((_, runs)) => runs.push(r.samples.clone()),
            None => groups.push((name, vec![r.samples.clone()])),
        }
    }
    let differences = pairwise(&groups);
    if !differences.is_empty() {
        out.push_str("\n### Paired differences\n\n");
        out.push_str(&differences_markdown(&differences));
    }
    if results.iter().any(|r| r.matrix.is_joint()) {
        out.push_str(
            "\nMultitask is the upper bound, not a continual run: one model trained on all tasks \
             at once (steps_per_task x M steps), evaluated once on every task. FWT and NBT are \
             undefined for it (n/a); AUC = Final SR.\n",
        );
    }
    out.push_str(match measure {
        Measure::SuccessRate => "\n## Success matrices (%)\n\n",
        _ => "\n## Matrices R\n\n",
    });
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

#[cfg(test)]
mod tests {
    use super::*;

    fn task(index: usize, instruction: &str, name: Option<&str>) -> Task {
        Task {
            index,
            instruction: instruction.into(),
            name: name.map(str::to_string),
        }
    }

    #[test]
    fn tasks_are_selected_by_name_instruction_or_the_simulators_name() {
        // As `stellar export` writes them: instructions only.
        let all = vec![
            task(0, "Hammer a screw on the wall.", None),
            task(1, "Bypass a wall and push a puck to a goal.", None),
            task(2, "open the middle layer of the drawer", None),
        ];
        let want = |w: &[&str]| {
            let w: Vec<String> = w.iter().map(|s| s.to_string()).collect();
            select_tasks(&all, &w, Path::new("data"))
                .map(|t| t.iter().map(|t| t.index).collect::<Vec<_>>())
        };
        assert_eq!(want(&["push-wall-v3", "hammer-v3"]).unwrap(), vec![1, 0]);
        assert_eq!(want(&["Hammer a screw on the wall."]).unwrap(), vec![0]);
        // LIBERO's name, or its benchmark wording, for a task stored by its BDDL wording.
        assert_eq!(
            want(&["libero_goal/open_the_middle_drawer_of_the_cabinet"]).unwrap(),
            vec![2]
        );
        assert_eq!(
            want(&["open the middle drawer of the cabinet"]).unwrap(),
            vec![2]
        );
        let err = want(&["reach-v3"]).unwrap_err().to_string();
        assert!(err.contains("unknown task `reach-v3`"), "{err}");
    }

    #[test]
    fn sim_on_unknown_tasks_is_an_error_and_auto_goes_offline() {
        let mut cfg = StellarConfig::preset("cpu-small").unwrap();
        let tasks = vec![
            task(0, "Hammer a screw on the wall.", None),
            task(1, "fold the towel", Some("towel")),
        ];
        cfg.eval.mode = EvalMode::Sim;
        let err = evaluation(&cfg, &tasks).unwrap_err().to_string();
        assert!(
            err.contains("no simulator knows 1 of the 2 tasks: `towel` (\"fold the towel\")"),
            "{err}"
        );
        cfg.eval.mode = EvalMode::Auto;
        assert_eq!(
            evaluation(&cfg, &tasks).unwrap(),
            (EvalMode::Offline, Measure::ActionError)
        );
        // An open stream with no task yet: Meta-World's, as before.
        cfg.eval.mode = EvalMode::Sim;
        assert_eq!(
            evaluation(&cfg, &[]).unwrap(),
            (EvalMode::Sim, Measure::SuccessRate)
        );
    }

    #[test]
    fn the_simulator_is_asked_for_its_own_name_of_each_task() {
        let stored = task(
            3,
            "Open the middle layer of the drawer.",
            Some("goal_file_3"),
        );
        let names = SimTaskNames::new(SimBackend::Libero, std::slice::from_ref(&stored));
        let asked = names.named(&stored);
        assert_eq!(
            asked.name.as_deref(),
            Some("libero_goal/open_the_middle_drawer_of_the_cabinet")
        );
        assert_eq!((asked.index, &asked.instruction), (3, &stored.instruction));
        let mw = task(0, "Hammer a screw on the wall.", None);
        let names = SimTaskNames::new(SimBackend::MetaWorld, std::slice::from_ref(&mw));
        assert_eq!(names.named(&mw).name.as_deref(), Some("hammer-v3"));
    }
}
