//! A run as a Rerun recording: the trainer's step logs, knowledge updates and inspections and
//! the evaluation rows, turned into [`RerunSink`] calls on the `step` (global training step)
//! and `task` (stage) timelines.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use indicatif::MultiProgress;
use ndarray::Array2;
use stellar_data::Task;
use stellar_report::{Measure, SuccessMatrix};
use stellar_rerun::{At, RerunSink, SinkTarget};
use stellar_trainer::{Inspection, KnowledgeUpdate, StepLog};

use crate::sinks::say;

/// A [`RunLog`] shared between the run (which opens and closes it) and its learner.
pub type SharedRunLog = Arc<Mutex<RunLog>>;

/// Samples of each task whose predicted chunks and expert usage are logged at its end.
pub const INSPECTED_SAMPLES: usize = 4;

/// The recording of one (variant, seed) run.
#[derive(Debug)]
pub struct RunLog {
    sink: Option<RerunSink>,
    target: SinkTarget,
    /// Dataset task index -> stage (learning position).
    stages: BTreeMap<usize, usize>,
    names: Vec<String>,
    steps_per_task: u64,
    rows: Vec<Vec<Option<f64>>>,
    /// What the rows measure.
    measure: Measure,
    /// The last latents each finished stage gave the knowledge space (n x D), drawn with
    /// later stages' so the view shows everything memoVB holds.
    kept: BTreeMap<usize, Array2<f64>>,
}

/// The display name of a task: its benchmark name, else its instruction.
pub fn task_name(t: &Task) -> String {
    t.name.clone().unwrap_or_else(|| t.instruction.clone())
}

/// The target of one run: with several runs in one experiment, a file target gets the run's
/// `_<variant>_seed<seed>` before `.rrd` (one recording per file); a live URL is shared (the
/// viewer lists the recordings by name).
pub fn run_target(base: &SinkTarget, slug: &str, seed: u64, several: bool) -> SinkTarget {
    match base {
        SinkTarget::File(path) if several => {
            let stem = path
                .file_stem()
                .map_or_else(|| "stellar".into(), |s| s.to_string_lossy().into_owned());
            SinkTarget::File(path.with_file_name(format!("{stem}_{slug}_seed{seed}.rrd")))
        }
        other => other.clone(),
    }
}

/// The `--rerun` argument: `None` means `<out>/stellar.rrd`, `none` means no recording.
pub fn rerun_arg(arg: Option<&str>, out: &Path) -> anyhow::Result<Option<SinkTarget>> {
    match arg {
        Some("none") => Ok(None),
        Some(s) => Ok(Some(SinkTarget::parse(s)?)),
        None => Ok(Some(SinkTarget::File(out.join("stellar.rrd")))),
    }
}

impl RunLog {
    /// Opens the recording `name` at `target` for `tasks` in learning order and logs their
    /// names (the annotation context of the knowledge view).
    pub fn open(
        target: &SinkTarget,
        name: &str,
        tasks: &[Task],
        steps_per_task: usize,
    ) -> Result<Self, stellar_rerun::Error> {
        let sink = RerunSink::open(target, name)?;
        let names: Vec<String> = tasks.iter().map(task_name).collect();
        sink.log_tasks(&names)?;
        Ok(Self {
            sink: Some(sink),
            target: target.clone(),
            stages: tasks
                .iter()
                .enumerate()
                .map(|(s, t)| (t.index, s))
                .collect(),
            names,
            steps_per_task: steps_per_task as u64,
            rows: Vec::new(),
            measure: Measure::SuccessRate,
            kept: BTreeMap::new(),
        })
    }

    /// Adds a task that arrived after the recording opened (an open task stream).
    pub fn add_task(&mut self, task: &Task) -> Result<(), stellar_rerun::Error> {
        if self.stages.contains_key(&task.index) {
            return Ok(());
        }
        self.stages.insert(task.index, self.names.len());
        self.names.push(task_name(task));
        // Earlier rows of R did not evaluate the new task.
        for row in &mut self.rows {
            row.push(None);
        }
        self.sink()?.log_tasks(&self.names)
    }

    fn stage(&self, task_index: usize) -> usize {
        self.stages.get(&task_index).copied().unwrap_or(task_index)
    }

    fn at(&self, task_index: usize, step: usize) -> At {
        let stage = self.stage(task_index);
        At {
            step: stage as u64 * self.steps_per_task + step as u64,
            task: stage,
        }
    }

    /// The end of a stage on the `step` timeline.
    fn stage_end(&self, stage: usize) -> At {
        At {
            step: ((stage as u64 + 1) * self.steps_per_task).saturating_sub(1),
            task: stage,
        }
    }

    fn sink(&self) -> Result<&RerunSink, stellar_rerun::Error> {
        self.sink.as_ref().ok_or_else(|| {
            stellar_rerun::Error::input("rerun", format!("{} was closed", self.target))
        })
    }

    /// One optimisation step: `train/loss/*` and the component count.
    pub fn step(&self, s: &StepLog) -> Result<(), stellar_rerun::Error> {
        let at = self.at(s.task, s.step);
        let l = &s.loss;
        let sink = self.sink()?;
        sink.log_losses(
            at,
            &[
                ("total", l.total),
                ("sm", l.sm),
                ("bal", l.bal),
                ("recon_lang", l.recon_lang),
                ("recon_obs", l.recon_obs),
                ("kl", l.kl),
            ],
        )?;
        if let Some(k) = s.components {
            sink.log_component_count(at, k)?;
        }
        Ok(())
    }

    /// One knowledge-space update: its latents with the kept latents of earlier stages, and
    /// its components.
    pub fn knowledge(&mut self, u: &KnowledgeUpdate) -> Result<(), stellar_rerun::Error> {
        let at = self.at(u.task, u.step);
        let d = u.snapshot.d;
        if u.latents.ncols() != d {
            return Err(stellar_rerun::Error::input(
                "knowledge update latents",
                format!("{} columns, the snapshot has D = {d}", u.latents.ncols()),
            ));
        }
        let current = u.latents.as_ref().clone();
        let n = current.nrows();
        let mut rows: Vec<f64> = Vec::new();
        let mut tasks: Vec<usize> = Vec::new();
        for (&stage, x) in self.kept.iter().filter(|(s, _)| **s != at.task) {
            if x.ncols() == d {
                rows.extend(x.iter().copied());
                tasks.extend(std::iter::repeat_n(stage, x.nrows()));
            }
        }
        rows.extend(current.iter().copied());
        tasks.extend(std::iter::repeat_n(at.task, n));
        let all = Array2::from_shape_vec((tasks.len(), d), rows)
            .map_err(|e| stellar_rerun::Error::input("knowledge latents", e.to_string()))?;
        self.sink()?
            .log_knowledge(at, all.view(), &tasks, &u.snapshot)?;
        self.kept.insert(at.task, current);
        Ok(())
    }

    /// What the policy did on a few samples of `task` at its end: expert usage and
    /// predicted vs demonstrated chunks.
    pub fn inspection(&self, task: &Task, ins: &Inspection) -> Result<(), stellar_rerun::Error> {
        let at = self.stage_end(self.stage(task.index));
        let name = task_name(task);
        let sink = self.sink()?;
        sink.log_expert_usage(at, &name, &ins.expert_usage)?;
        sink.log_action_chunks(at, &name, &ins.predicted, &ins.demonstrated)
    }

    /// Says what the evaluation rows measure (success rates unless set).
    pub fn set_measure(&mut self, measure: Measure) {
        self.measure = measure;
    }

    /// One evaluation row (success, or action error, on each task seen so far, in learning
    /// order; nothing is logged for a run that is not evaluated).
    pub fn evaluation(&mut self, row: &[f64]) -> Result<(), stellar_rerun::Error> {
        if self.measure == Measure::NotEvaluated {
            return Ok(());
        }
        let stage = self.rows.len();
        if row.len() > self.names.len() {
            return Err(stellar_rerun::Error::input(
                "evaluation row",
                format!("{} rates for {} tasks", row.len(), self.names.len()),
            ));
        }
        let mut cells: Vec<Option<f64>> = row.iter().copied().map(Some).collect();
        cells.resize(self.names.len(), None);
        let mut rows = self.rows.clone();
        rows.push(cells);
        let matrix = SuccessMatrix::with_measure(
            self.names.clone(),
            rows.clone(),
            self.measure,
            "rerun log",
        )
        .map_err(|e| stellar_rerun::Error::input("evaluation row", e.to_string()))?;
        self.rows = rows;
        self.sink()?.log_success(self.stage_end(stage), &matrix)
    }

    /// Flushes and closes the recording.
    pub fn close(&mut self) -> Result<(), stellar_rerun::Error> {
        match self.sink.take() {
            Some(sink) => sink.close(),
            None => Ok(()),
        }
    }
}

/// Runs `f` on the shared log, if any. A failure is reported once above the progress bars
/// and stops the logging, never the run: Rerun is a view of the experiment, not its result.
pub fn with_log(
    log: Option<&SharedRunLog>,
    bars: &MultiProgress,
    f: impl FnOnce(&mut RunLog) -> Result<(), stellar_rerun::Error>,
) {
    let Some(log) = log else { return };
    let Ok(mut guard) = log.lock() else { return };
    if guard.sink.is_none() {
        return;
    }
    if let Err(e) = f(&mut guard) {
        say(
            bars,
            format!("{e}; Rerun logging stops here, the run goes on"),
        );
        guard.sink = None;
    }
}
