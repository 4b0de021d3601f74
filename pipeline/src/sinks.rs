//! The dataflow's sink operators: the checkpoint writer (with the loss log), the Rerun
//! recording and the progress display. Each consumes streams of the graph; none feeds anything
//! back.

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::{Arc, Mutex};

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use stellar_data::{TaskRound, position_of, task_round};
use stellar_eval::EvalRow;
use stellar_knowledge::{MemoVbState, SkillState};
use stellar_memovb::KnowledgeUpdate;
use stellar_replay::ReplaySaved;
use stellar_report::{LossLog, LossRow, Measure};
use stellar_trainer::{StepLog, TaskCheckpoint, TaskDone};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::Capability;
use timely::dataflow::operators::Inspect;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;
use timely::progress::frontier::MutableAntichain;

use crate::checkpoint::{CheckpointParts, Checkpointer, InTask};
use crate::dataflow::StageResult;
use crate::error::StageError;
use crate::rerun_log::{SharedRunLog, with_log};

/// Where a run's results go besides the captured outcome.
pub struct Sinks {
    /// Checkpoints after every task (None: none, e.g. the multitask bound).
    pub checkpoints: Option<Checkpointer>,
    /// The run's Rerun recording.
    pub rerun: Option<SharedRunLog>,
    /// The run's loss log (`losses_<variant>_seed<seed>.csv`; None on a peer process).
    pub losses: Option<Mutex<LossLog>>,
    /// Progress bars and lines.
    pub progress: Progress,
}

/// Progress bars of one run.
#[derive(Clone)]
pub struct Progress {
    /// The bars.
    pub bars: MultiProgress,
    /// The run's label (`T-Stellar s0`).
    pub label: String,
    /// Steps per task (the bar's length).
    pub steps_per_task: usize,
    /// What the evaluation measures.
    pub measure: Measure,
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

impl Progress {
    /// A training bar per task, fed by the step logs.
    pub fn steps_sink(&self, steps: &Stream<'_, TaskRound, Vec<StepLog>>) {
        let me = self.clone();
        let mut current: Option<(usize, ProgressBar)> = None;
        steps.clone().inspect(move |s| {
            if current.as_ref().map(|(t, _)| *t) != Some(s.task) {
                if let Some((_, pb)) = current.take() {
                    pb.finish();
                }
                let pb = bar(
                    &me.bars,
                    me.steps_per_task as u64,
                    format!("{} train task {}", me.label, s.task),
                );
                current = Some((s.task, pb));
            }
            if let Some((_, pb)) = current.as_ref() {
                pb.inc(1);
                if s.step % 10 == 0 {
                    let k = s.components.map_or(String::new(), |k| format!(" K={k}"));
                    pb.set_message(format!("loss {:.3}{k}", s.loss.total));
                }
                if s.step + 1 >= me.steps_per_task {
                    pb.finish_with_message(format!("loss {:.3}", s.loss.total));
                }
            }
        });
    }

    /// Called by the evaluate stage after each task's rollouts.
    pub fn eval_callback(&self) -> stellar_eval::OnTask {
        let me = self.clone();
        Box::new(move |task, rate| {
            let name = task
                .name
                .clone()
                .unwrap_or_else(|| task.instruction.clone());
            say(
                &me.bars,
                format!("{}: {name}: {}", me.label, me.score(rate)),
            );
        })
    }

    /// One score as people read it: a success rate in percent, an action error as it is.
    fn score(&self, v: f64) -> String {
        match self.measure {
            Measure::SuccessRate => format!("{:.0}% success", v * 100.0),
            _ => format!("action error {v:.4}"),
        }
    }

    /// A line per finished task.
    pub fn done_line(&self, d: &TaskDone) {
        let name = d
            .task
            .name
            .clone()
            .unwrap_or_else(|| format!("\"{}\"", d.task.instruction));
        let pct: Vec<String> = d
            .row
            .row
            .iter()
            .map(|&v| match self.measure {
                Measure::SuccessRate => format!("{:.0}%", v * 100.0),
                _ => format!("{v:.4}"),
            })
            .collect();
        let seen = match self.measure {
            Measure::SuccessRate => "success on the seen tasks",
            Measure::ActionError => "action error on the seen tasks (lower is better)",
            Measure::NotEvaluated => "not evaluated",
        };
        let k = d.log.knowledge.last().map_or(String::new(), |u| {
            format!(", {} knowledge components", u.snapshot.k)
        });
        say(
            &self.bars,
            format!(
                "{}: learned {name} in {:.0} s (loss {:.3}{k}, replay {} samples); {seen}: {} \
                 ({:.0} s)",
                self.label,
                d.log.train_time.as_secs_f64(),
                d.log.final_loss.total,
                d.log.replay_len,
                pct.join(", "),
                d.row.took.as_secs_f64()
            ),
        );
    }
}

/// The Rerun sink: every step's losses and K, every knowledge update, each task's inspection
/// and each row of R.
pub fn rerun_sink<'s>(
    sinks: &Arc<Sinks>,
    steps: &Stream<'s, TaskRound, Vec<StepLog>>,
    updates: &Stream<'s, TaskRound, Vec<KnowledgeUpdate>>,
    done: &Stream<'s, TaskRound, Vec<TaskDone>>,
    rows: &Stream<'s, TaskRound, Vec<EvalRow>>,
) {
    let Some(log) = sinks.rerun.clone() else {
        return;
    };
    let bars = sinks.progress.bars.clone();
    let (l, b) = (log.clone(), bars.clone());
    steps
        .clone()
        .inspect(move |s| with_log(Some(&l), &b, |r| r.step(s)));
    let (l, b) = (log.clone(), bars.clone());
    updates
        .clone()
        .inspect(move |u| with_log(Some(&l), &b, |r| r.knowledge(u)));
    let (l, b) = (log.clone(), bars.clone());
    done.clone().inspect(move |d| {
        if let Some(ins) = &d.inspection {
            with_log(Some(&l), &b, |r| r.inspection(&d.task, ins));
        }
    });
    rows.clone().inspect(move |row| {
        with_log(Some(&log), &bars, |r| {
            r.add_task(&row.learned)?;
            r.evaluation(&row.row)
        })
    });
}

/// What the checkpoint sink emits.
pub struct Checkpointed<'s> {
    /// The stage of every task whose checkpoint is written (or, without checkpoints, that is
    /// complete), once written.
    pub done: Stream<'s, TaskRound, Vec<usize>>,
    /// Checkpoints that could not be written.
    pub failures: Stream<'s, TaskRound, Vec<StageError>>,
}

/// What the checkpoint sink takes from `train`: finished tasks, checkpoints inside tasks,
/// step logs.
pub type TrainOutputs<'a, 's> = (
    &'a Stream<'s, TaskRound, Vec<TaskDone>>,
    &'a Stream<'s, TaskRound, Vec<TaskCheckpoint>>,
    &'a Stream<'s, TaskRound, Vec<StepLog>>,
);

/// A step log as a row of the loss log, at stage `stage`.
fn loss_row(stage: usize, s: &StepLog) -> LossRow {
    let l = &s.loss;
    LossRow {
        stage,
        task: s.task,
        step: s.step,
        total: l.total,
        sm: l.sm,
        bal: l.bal,
        recon_lang: l.recon_lang,
        recon_obs: l.recon_obs,
        kl: l.kl,
        components: s.components,
    }
}

/// The knowledge space's state as checkpoints hold it: memoVB's and TS-Stellar's skills.
pub type KnowledgeState = Arc<(MemoVbState, Option<SkillState>)>;

/// The checkpoint sink: once the frontier of all three inputs has passed a task, everything
/// about it is known (the trainer's policy and row, the replay buffer after it, the knowledge
/// space's last state at or before it): it writes the checkpoint after that task, a
/// consistent cut at the task boundary.
///
/// Inside a task, `train` emits a [`TaskCheckpoint`] at the round it is in, between two steps
/// and never while a round is out: at round r, the knowledge state that goes with it is round
/// r - 1's update (at time (task, r - 1) on the knowledge stream; `train` got it at (task, r)
/// through the feedback edge), or, before the task's first update, the last state before the
/// task (`initial` at the run's start). The sink writes it once the replay buffer before the
/// task is in and the tasks before it are written.
///
/// It also appends the step logs to the loss log, before any checkpoint it writes in the same
/// activation: `train` emits a step's log before a checkpoint after that step, so a
/// checkpoint on disk always has its steps' rows on disk, and a resumed run's log cut back to
/// its checkpoint is the uninterrupted run's.
pub fn checkpoint_sink<'s>(
    sinks: &Arc<Sinks>,
    done_before: &[StageResult],
    initial: Option<KnowledgeState>,
    (done, in_task, steps): TrainOutputs<'_, 's>,
    saved: &Stream<'s, TaskRound, Vec<ReplaySaved>>,
    updates: &Stream<'s, TaskRound, Vec<KnowledgeUpdate>>,
) -> Checkpointed<'s> {
    let mut builder = OperatorBuilder::new("Checkpoint".to_owned(), done.scope());
    let mut done_in = builder.new_input(done.clone(), Pipeline);
    let mut in_task_in = builder.new_input(in_task.clone(), Pipeline);
    let mut saved_in = builder.new_input(saved.clone(), Pipeline);
    let mut updates_in = builder.new_input(updates.clone(), Pipeline);
    let mut steps_in = builder.new_input(steps.clone(), Pipeline);
    let (written_out, written) = builder.new_output::<Vec<usize>>();
    let (fail_out, failures) = builder.new_output::<Vec<StageError>>();
    let mut written_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<usize>>>::from(written_out);
    let mut fail_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<StageError>>>::from(fail_out);
    let sinks = Arc::clone(sinks);
    let mut state = CheckpointState::new(done_before, initial);
    builder.build(move |_| {
        move |frontiers| {
            let (mut written_s, mut fail_s) = (written_out.activate(), fail_out.activate());
            let ports = [written_s.output_index(), fail_s.output_index()];
            steps_in.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    let rows = batch.iter().map(|s| loss_row(position_of(time), s));
                    state.rows.extend(rows);
                }
            });
            state.append_losses(&sinks);
            done_in.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    for d in batch.drain(..) {
                        let caps = ports.map(|p| cap.delayed(&time, p));
                        state.pending.insert(d.stage, (caps, d));
                    }
                }
            });
            saved_in.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    for s in batch.drain(..) {
                        state.replay.insert(position_of(time), s);
                    }
                }
            });
            updates_in.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    for u in batch.drain(..) {
                        state.knowledge.insert(time, (u.state, u.batches));
                    }
                }
            });
            in_task_in.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    for c in batch.drain(..) {
                        state.inside.push((cap.delayed(&time, ports[1]), c));
                    }
                }
            });
            let mut emitted = Emitted::default();
            state.write_finished_tasks(&sinks, frontiers, &mut emitted);
            state.write_in_task(&sinks, &mut emitted);
            for (cap, stage) in emitted.written {
                written_s.session(&cap).give(stage);
            }
            for (cap, error) in emitted.failed {
                fail_s.session(&cap).give(error);
            }
        }
    });
    Checkpointed {
        done: written,
        failures,
    }
}

/// What the checkpoint sink holds between its activations.
struct CheckpointState {
    /// The stages written so far (the checkpoint's first), each with its row of R.
    stages: Vec<StageResult>,
    /// Finished tasks by stage, with capabilities for their written mark and failure.
    pending: BTreeMap<usize, ([Capability<TaskRound>; 2], TaskDone)>,
    /// The replay buffer before and after each task, by stage.
    replay: BTreeMap<usize, ReplaySaved>,
    /// The knowledge space's states by time, with the memoVB batches of the update.
    knowledge: BTreeMap<TaskRound, (KnowledgeState, Range<usize>)>,
    /// Checkpoints inside tasks, in order, with a capability for their failure.
    inside: Vec<(Capability<TaskRound>, TaskCheckpoint)>,
    /// Set by the first failed checkpoint: nothing more is written.
    stopped: bool,
    /// Loss rows of this activation, not yet appended.
    rows: Vec<LossRow>,
    /// Set once appending to the loss log failed (said once).
    losses_failed: bool,
}

/// What one activation of the checkpoint sink emits: written stages and failures.
#[derive(Default)]
struct Emitted {
    written: Vec<(Capability<TaskRound>, usize)>,
    failed: Vec<(Capability<TaskRound>, StageError)>,
}

impl CheckpointState {
    /// The state before the run's first task: the checkpoint's stages and the restored (or
    /// empty) knowledge space.
    fn new(done_before: &[StageResult], initial: Option<KnowledgeState>) -> Self {
        let mut knowledge = BTreeMap::new();
        if let Some(state) = initial {
            // Before everything: the restored (or empty) space.
            knowledge.insert(0, (state, 0..0));
        }
        Self {
            stages: done_before.to_vec(),
            pending: BTreeMap::new(),
            replay: BTreeMap::new(),
            knowledge,
            inside: Vec::new(),
            stopped: false,
            rows: Vec::new(),
            losses_failed: false,
        }
    }

    /// Appends the activation's loss rows to the loss log (before any checkpoint it writes).
    fn append_losses(&mut self, sinks: &Sinks) {
        if let Some(losses) = sinks.losses.as_ref().filter(|_| !self.losses_failed)
            && !self.rows.is_empty()
        {
            let appended = losses
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .append(&self.rows);
            if let Err(e) = appended {
                // The log is a record, not the run: say so once and learn on.
                say(
                    &sinks.progress.bars,
                    format!("{}: the loss log stops here: {e}", sinks.progress.label),
                );
                self.losses_failed = true;
            }
        }
        self.rows.clear();
    }

    /// Writes the checkpoint after every finished task the frontiers have passed, in order.
    fn write_finished_tasks(
        &mut self,
        sinks: &Sinks,
        frontiers: &[MutableAntichain<TaskRound>],
        emitted: &mut Emitted,
    ) {
        while let Some((&stage, _)) = self.pending.iter().next() {
            let boundary = task_round(stage + 1, 0);
            if frontiers.iter().any(|f| f.less_than(&boundary)) {
                break;
            }
            let Some(([written_cap, fail_cap], d)) = self.pending.remove(&stage) else {
                break;
            };
            sinks.progress.done_line(&d);
            self.stages.push(StageResult {
                stage,
                task: d.task.clone(),
                row: d.row.row.clone(),
                samples: d.row.samples.clone(),
            });
            let state = self
                .knowledge
                .range(..boundary)
                .next_back()
                .map(|(_, (s, _))| Arc::clone(s));
            // Older states are no longer needed: keep the last one at or before the cut.
            if let Some((&latest, _)) = self.knowledge.range(..boundary).next_back() {
                self.knowledge = self.knowledge.split_off(&latest);
            }
            let written = match (&sinks.checkpoints, self.stopped) {
                (Some(ck), false) => {
                    let Some(saved) = self.replay.remove(&stage) else {
                        emitted.failed.push((
                            fail_cap,
                            StageError::checkpoint(
                                stage,
                                anyhow::anyhow!("the replay buffer after the task never arrived"),
                            ),
                        ));
                        self.stopped = true;
                        continue;
                    };
                    let parts = CheckpointParts {
                        policy: Arc::clone(&d.policy),
                        knowledge: state,
                        replay: saved.buffer,
                    };
                    ck.write(&parts, &self.stages).map(|_| ())
                }
                _ => Ok(()),
            };
            match written {
                Ok(()) => emitted.written.push((written_cap, stage)),
                Err(e) => {
                    emitted
                        .failed
                        .push((fail_cap, StageError::checkpoint(stage, e)));
                    self.stopped = true;
                }
            }
        }
    }

    /// Writes the checkpoints inside a task, in order, once what goes with them is in (the
    /// replay buffer before the task, the tasks before it written, the knowledge state).
    fn write_in_task(&mut self, sinks: &Sinks, emitted: &mut Emitted) {
        if self.stopped || sinks.checkpoints.is_none() {
            self.inside.clear();
        }
        while let Some((_, c)) = self.inside.first() {
            let stage = c.stage;
            if stage < self.stages.len() {
                // The task is done and its own checkpoint written: this one is superseded.
                self.inside.remove(0);
                continue;
            }
            let state = if c.progress.next_update > 0 {
                self.knowledge
                    .get(&task_round(stage, c.progress.next_update - 1))
                    .cloned()
            } else {
                self.knowledge
                    .range(..task_round(stage, 0))
                    .next_back()
                    .map(|(_, s)| s.clone())
            };
            let has_knowledge = !self.knowledge.is_empty();
            let ready = stage == self.stages.len()
                && self.replay.contains_key(&stage)
                && (state.is_some() || !has_knowledge || c.progress.next_update == 0);
            if !ready {
                break;
            }
            let (fail_cap, c) = self.inside.remove(0);
            let Some(ck) = &sinks.checkpoints else { break };
            let Some(saved) = self.replay.get(&stage) else {
                break;
            };
            let knowledge_batches = state
                .as_ref()
                .filter(|_| c.progress.next_update > 0)
                .map(|(_, b)| [b.start, b.end]);
            let parts = CheckpointParts {
                policy: Arc::clone(&c.policy),
                knowledge: state.map(|(s, _)| s),
                replay: Arc::clone(&saved.before),
            };
            let record = InTask {
                stage,
                task_index: c.task.index,
                progress: c.progress.clone(),
                knowledge_batches,
            };
            if let Err(e) = ck.write_in_task(&parts, &c.optimizer, record, &self.stages) {
                emitted
                    .failed
                    .push((fail_cap, StageError::checkpoint(stage, e)));
                self.stopped = true;
                self.inside.clear();
            }
        }
    }
}
