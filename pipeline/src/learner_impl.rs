//! The real learner of the pipeline: a [`ContinualTrainer`] evaluated in a simulator.

use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use stellar_data::{Environment, Task};
use stellar_replay::ChunkSample;
use stellar_trainer::{ContinualTrainer, TaskLog};

use crate::learner::Learner;
use crate::rerun_log::{INSPECTED_SAMPLES, SharedRunLog, with_log};

/// What the learner records per task, for reports and Rerun.
#[derive(Debug, Clone)]
pub struct TaskRecord {
    /// The task.
    pub task: Task,
    /// The trainer's log of it.
    pub log: TaskLog,
    /// Evaluation wall time after it.
    pub eval_time: Duration,
}

/// Trains with a [`ContinualTrainer`] and evaluates in an [`Environment`], showing progress.
pub struct SimLearner<T: stellar_policy::TextEncoder, E: Environment> {
    trainer: ContinualTrainer<T>,
    env: E,
    episodes: usize,
    max_steps: usize,
    bars: MultiProgress,
    label: String,
    records: std::sync::Arc<std::sync::Mutex<Vec<TaskRecord>>>,
    rerun: Option<SharedRunLog>,
}

impl<T: stellar_policy::TextEncoder, E: Environment> SimLearner<T, E> {
    /// A learner; `records` receives one [`TaskRecord`] per learned task.
    pub fn new(
        trainer: ContinualTrainer<T>,
        env: E,
        episodes: usize,
        max_steps: usize,
        bars: MultiProgress,
        label: String,
        records: std::sync::Arc<std::sync::Mutex<Vec<TaskRecord>>>,
    ) -> Self {
        Self {
            trainer,
            env,
            episodes,
            max_steps,
            bars,
            label,
            records,
            rerun: None,
        }
    }

    /// Logs training, the knowledge space, inspections and evaluations to `log` too.
    pub fn with_rerun(mut self, log: Option<SharedRunLog>) -> Self {
        self.rerun = log;
        self
    }

    /// At a task's end: its knowledge updates, then expert usage and predicted vs
    /// demonstrated chunks on a few evenly spaced samples (only when Rerun is on).
    fn log_task_end(&mut self, task: &Task, samples: &[ChunkSample], log: &TaskLog) {
        if self.rerun.is_none() || samples.is_empty() {
            return;
        }
        with_log(self.rerun.as_ref(), &self.bars, |r| {
            log.knowledge.iter().try_for_each(|u| r.knowledge(u))
        });
        let n = INSPECTED_SAMPLES.min(samples.len());
        let picked: Vec<&ChunkSample> = (0..n).map(|i| &samples[i * samples.len() / n]).collect();
        match self.trainer.inspect(&picked, task.index as u64) {
            Ok(ins) => with_log(self.rerun.as_ref(), &self.bars, |r| {
                r.inspection(task, &ins)
            }),
            Err(e) => say(&self.bars, format!("inspecting {}: {e}", task.instruction)),
        }
    }
}

/// Prints a line above the bars, or to stderr when the bars are hidden (not a terminal), so
/// logs of unattended runs still show progress.
pub fn say(bars: &MultiProgress, line: String) {
    if bars.is_hidden() {
        eprintln!("{line}");
    } else {
        let _ = bars.println(line);
    }
}

/// [`say`] for a single bar.
pub fn say_bar(pb: &ProgressBar, line: String) {
    if pb.is_hidden() {
        eprintln!("{line}");
    } else {
        pb.println(line);
    }
}

fn bar(bars: &MultiProgress, len: u64, prefix: String) -> ProgressBar {
    let pb = bars.add(ProgressBar::new(len));
    pb.set_style(
        ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(prefix);
    pb
}

impl<T: stellar_policy::TextEncoder, E: Environment> Learner for SimLearner<T, E> {
    fn learn_task(&mut self, task: &Task, samples: Vec<ChunkSample>) -> anyhow::Result<()> {
        let name = task
            .name
            .clone()
            .unwrap_or_else(|| format!("\"{}\"", task.instruction));
        let steps = self.trainer_steps();
        let pb = bar(
            &self.bars,
            steps as u64,
            format!("{} train {name}", self.label),
        );
        let (rerun, bars) = (self.rerun.as_ref(), &self.bars);
        let log = self.trainer.learn_task(task, &samples, &mut |s| {
            with_log(rerun, bars, |r| r.step(&s));
            pb.inc(1);
            if s.step % 10 == 0 {
                let k = s.components.map_or(String::new(), |k| format!(" K={k}"));
                pb.set_message(format!("loss {:.3}{k}", s.loss.total));
            }
        })?;
        pb.finish_with_message(format!("loss {:.3}", log.final_loss.total));
        self.log_task_end(task, &samples, &log);
        let k = self.trainer.knowledge().map_or(String::new(), |ks| {
            format!(", {} knowledge components", ks.k())
        });
        say(
            &self.bars,
            format!(
                "{}: learned {name} in {:.0} s (loss {:.3}{k}, replay {} samples)",
                self.label,
                log.train_time.as_secs_f64(),
                log.final_loss.total,
                log.replay_len
            ),
        );
        self.records
            .lock()
            .map_err(|_| anyhow::anyhow!("records poisoned"))?
            .push(TaskRecord {
                task: task.clone(),
                log,
                eval_time: Duration::ZERO,
            });
        Ok(())
    }

    fn evaluate(&mut self, tasks: &[Task]) -> anyhow::Result<Vec<f64>> {
        let started = std::time::Instant::now();
        let pb = bar(
            &self.bars,
            tasks.len() as u64,
            format!("{} eval", self.label),
        );
        let mut row = Vec::with_capacity(tasks.len());
        for task in tasks {
            let r = self.trainer.evaluate(
                &mut self.env,
                std::slice::from_ref(task),
                self.episodes,
                self.max_steps,
            )?;
            row.extend(r);
            pb.inc(1);
        }
        let pct: Vec<String> = row.iter().map(|v| format!("{:.0}%", v * 100.0)).collect();
        pb.finish_with_message(pct.join(" "));
        with_log(self.rerun.as_ref(), &self.bars, |r| r.evaluation(&row));
        say(
            &self.bars,
            format!(
                "{}: success on the {} seen task(s): {} ({:.0} s)",
                self.label,
                tasks.len(),
                pct.join(", "),
                started.elapsed().as_secs_f64()
            ),
        );
        if let Ok(mut records) = self.records.lock()
            && let Some(last) = records.last_mut()
        {
            last.eval_time = started.elapsed();
        }
        Ok(row)
    }
}

impl<T: stellar_policy::TextEncoder, E: Environment> SimLearner<T, E> {
    fn trainer_steps(&self) -> usize {
        self.trainer.steps_per_task()
    }

    /// The trainer (what a checkpoint saves).
    pub fn trainer(&self) -> &ContinualTrainer<T> {
        &self.trainer
    }
}
