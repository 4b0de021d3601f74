//! The continual-learning dataflow: the design card, one operator per stage.
//!
//! ```text
//!  episodes --> encode --> replay --> train ==(lends the model)==> latent --> knowledge
//!  (every       (every     (worker 0)   ^  \                                   |  (memo_stats:
//!   worker's     worker)                |   \==(lends the model)==> evaluate   |   every worker)
//!   shard)                              |                             |        |
//!                                       +--- feedback: rows of R -----+        |
//!                                       +--- feedback: knowledge snapshots ----+
//!  Across processes (`stellar run -n 2 -p 1 ...`): every process reads and encodes its shard
//!  and summarises its slices of the memoVB batches into `memo_stats`; the learner stays on
//!  worker 0 (see [`crate::cluster`]).
//!  sinks: checkpoint (train's TaskDone + replay's buffer + knowledge's state, written once the
//!         frontier has passed the task), Rerun, progress; outcomes leave through capture.
//! ```
//!
//! Timestamps are (stream position of the task, knowledge round): round 0 carries a task's
//! data; `train` moves to round r + 1 when it hands round r's items to `latent`, and waits for
//! the snapshot, which comes back through the feedback edge (summary `(0, 1)`) at round r + 1.
//! Only one task trains at a time; the next one is read, encoded and planned meanwhile.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};

use stellar_data::{Episode, Task, TaskRound, task_round};
use stellar_encode::{Encode, Rejected};
use stellar_eval::{EvalRow, EvalStage, Evaluate, Scorer};
use stellar_knowledge::{KnowledgeConfig, SpaceKind};
use stellar_memovb::{FitKnowledge, KnowledgeStreams, KnowledgeUpdate, Summarized};
use stellar_policy::{PolicyConfig, TextEncoder};
use stellar_replay::{Replay, ReplayBuffer, ReplayStage};
use stellar_trainer::{EncodeLatents, TaskDone, Train, TrainStage, TrainerConfig};
use timely::communication::WorkerGuards;
use timely::container::CapacityContainerBuilder;
use timely::dataflow::operators::capture::{Capture, Event};
use timely::dataflow::operators::vec::Map;
use timely::dataflow::operators::{Concat, ConnectLoop, Feedback, Input, Inspect, Probe};
use timely::dataflow::{InputHandle, ProbeHandle, Scope};
use timely::progress::Stamp;

use crate::checkpoint::Resume;
use crate::cluster::Cluster;
use crate::error::StageError;
use crate::feed::TaskFeed;
use crate::feeder::feed_tasks;
use crate::learner::{LearnerState, empty_space, knowledge_state, learner_state};
use crate::sinks::{Sinks, checkpoint_sink, rerun_sink};

/// One learning stage's outcome: the row of R after learning `task`.
#[derive(Debug, Clone, PartialEq)]
pub struct StageResult {
    /// 0-based stage (= position of the task in the stream).
    pub stage: usize,
    /// The task just learned.
    pub task: Task,
    /// Success on every task evaluated after it, in stream order.
    pub row: Vec<f64>,
    /// The per-episode values behind each cell of `row` (rollout successes as 1 / 0, or
    /// held-out episodes' action errors), for intervals and paired comparisons.
    pub samples: Vec<Vec<f64>>,
}

/// What a run produced.
#[derive(Debug, Default)]
pub struct RunOutcome {
    /// One result per learned task (the checkpoint's first, then this run's).
    pub stages: Vec<StageResult>,
    /// This run's finished tasks, with their training records.
    pub done: Vec<TaskDone>,
    /// Episodes that were skipped because they were malformed (the run went on without them).
    pub skipped: Vec<Rejected>,
    /// The first failure, if the run stopped early (after the stages it finished).
    pub failure: Option<StageError>,
    /// What every timely worker summarised into `memo_stats`, by global worker index (known
    /// to the process of worker 0).
    pub summarized: BTreeMap<usize, Summarized>,
}

/// The episodes of one task, in order, as a worker reads them.
pub type TaskEpisodes = Box<dyn Iterator<Item = Result<Episode, String>>>;

/// Builds the scorer of the evaluate stage.
pub type ScorerFactory = Arc<dyn Fn() -> Option<Box<dyn Scorer>> + Send + Sync>;

/// Everything the graph of one run is built from (the same on every worker).
pub struct RunSpec<E> {
    /// Actions per chunk.
    pub chunk: usize,
    /// The policy networks.
    pub policy: PolicyConfig,
    /// The knowledge space (used when `space` is some).
    pub knowledge: KnowledgeConfig,
    /// Which knowledge space the variant has.
    pub space: Option<SpaceKind>,
    /// The trainer's schedule and optimiser.
    pub trainer: TrainerConfig,
    /// Evaluate on these tasks after the (single) stage instead of the tasks seen so far.
    pub evaluate_on: Option<Vec<Task>>,
    /// A checkpoint to start from (at a task boundary or inside a task), with the stages it
    /// holds.
    pub restore: Option<Resume>,
    /// Samples inspected at each task's end (0: none).
    pub inspect: usize,
    /// The frozen text encoder (built on the worker that trains).
    pub text: Box<dyn Fn() -> anyhow::Result<E> + Send + Sync>,
    /// Builds the evaluation's scorer on the worker that evaluates (closed loop, offline, or
    /// None: no evaluation).
    pub scorer: ScorerFactory,
    /// Set to stop: no further task is read, the task in training is abandoned (the last
    /// checkpoint stays the last complete one).
    pub stop: Arc<AtomicBool>,
}

/// Runs the continual dataflow on `workers` threads in each process of `cluster` over the
/// tasks `feed` delivers.
pub fn run_continual<E, F>(
    spec: Arc<RunSpec<E>>,
    feed: Arc<F>,
    sinks: Arc<Sinks>,
    workers: usize,
    cluster: &Cluster,
) -> anyhow::Result<RunOutcome>
where
    E: TextEncoder + 'static,
    F: TaskFeed + 'static,
{
    let done_before = done_before_of(&spec);
    let first = done_before.len();
    let done_before_w = done_before.clone();
    let (senders, receivers) = captures();
    // Raised by the first failure (or by `spec.stop`): the feeders stop reading, and `train`
    // abandons its task instead of waiting for a reply that will not come.
    let halt = Arc::new(AtomicBool::new(false));
    let config = cluster.timely(workers);
    let guards = timely::execute(config, move |worker| {
        let index = worker.index();
        let peers = worker.peers();
        let halt = Arc::clone(&halt);
        let Some(tx) = senders.for_worker() else {
            return;
        };
        // The learner's state lives on worker 0; the other workers' stages stay empty. Every
        // worker builds the same graph, even when the learner cannot be set up (then no task
        // is fed and the error is the outcome).
        let state = if index == 0 {
            match learner_state(&spec) {
                Ok(s) => Some(s),
                Err(e) => {
                    halt.store(true, Ordering::SeqCst);
                    let _ = tx.fail.send(Event::Messages(
                        Stamp::from_elem(task_round(first, 0)),
                        vec![StageError::setup(e)],
                    ));
                    None
                }
            }
        } else {
            None
        };
        let mut episodes_in =
            InputHandle::<TaskRound, CapacityContainerBuilder<Vec<Episode>>>::new();
        let mut tasks_in = InputHandle::<TaskRound, CapacityContainerBuilder<Vec<Task>>>::new();
        let probe = ProbeHandle::new();
        worker.dataflow::<TaskRound, _, _>(|scope| {
            let graph = Graph {
                spec: &spec,
                sinks: &sinks,
                done_before: &done_before_w,
                halt: &halt,
                index,
            };
            graph.build(scope, state, tx, (&mut episodes_in, &mut tasks_in), &probe);
        });
        feed_tasks(
            worker,
            &*feed,
            &spec.stop,
            &halt,
            first,
            (index, peers),
            episodes_in,
            tasks_in,
            &probe,
        );
    })
    .map_err(|e| anyhow::anyhow!("starting timely: {e}"))?;
    join_workers(guards, cluster)?;
    Ok(receivers.outcome(done_before))
}

/// What a captured stream sends out of the workers.
type Captured<D> = Event<TaskRound, Vec<D>>;

/// The channels the captured streams leave the workers through, shared by the workers.
struct Senders {
    done: Mutex<mpsc::Sender<Captured<TaskDone>>>,
    fail: Mutex<mpsc::Sender<Captured<StageError>>>,
    skip: Mutex<mpsc::Sender<Captured<Rejected>>>,
    summarized: Mutex<mpsc::Sender<Captured<Summarized>>>,
}

/// One worker's own senders.
struct WorkerSenders {
    done: mpsc::Sender<Captured<TaskDone>>,
    fail: mpsc::Sender<Captured<StageError>>,
    skip: mpsc::Sender<Captured<Rejected>>,
    summarized: mpsc::Sender<Captured<Summarized>>,
}

/// Where the captured streams arrive, read once the workers have finished.
struct Receivers {
    done: mpsc::Receiver<Captured<TaskDone>>,
    fail: mpsc::Receiver<Captured<StageError>>,
    skip: mpsc::Receiver<Captured<Rejected>>,
    summarized: mpsc::Receiver<Captured<Summarized>>,
}

/// The channels of a run's captures.
fn captures() -> (Senders, Receivers) {
    let (done_tx, done) = mpsc::channel();
    let (fail_tx, fail) = mpsc::channel();
    let (skip_tx, skip) = mpsc::channel();
    let (summarized_tx, summarized) = mpsc::channel();
    (
        Senders {
            done: Mutex::new(done_tx),
            fail: Mutex::new(fail_tx),
            skip: Mutex::new(skip_tx),
            summarized: Mutex::new(summarized_tx),
        },
        Receivers {
            done,
            fail,
            skip,
            summarized,
        },
    )
}

impl Senders {
    /// A worker's clones of the senders (None when a lock is poisoned).
    fn for_worker(&self) -> Option<WorkerSenders> {
        let (done, fail, skip, summarized) = (
            self.done.lock().map(|t| t.clone()),
            self.fail.lock().map(|t| t.clone()),
            self.skip.lock().map(|t| t.clone()),
            self.summarized.lock().map(|t| t.clone()),
        );
        let (Ok(done), Ok(fail), Ok(skip), Ok(summarized)) = (done, fail, skip, summarized) else {
            return None;
        };
        Some(WorkerSenders {
            done,
            fail,
            skip,
            summarized,
        })
    }
}

impl Receivers {
    /// The run's outcome from what the workers captured: the stages before it and its own,
    /// the first failure, the skipped episodes and the summaries by worker.
    fn outcome(self, done_before: Vec<StageResult>) -> RunOutcome {
        let mut done: Vec<TaskDone> = messages(&self.done).into_iter().map(|(_, d)| d).collect();
        done.sort_by_key(|d| d.stage);
        let mut stages = done_before;
        stages.extend(done.iter().map(|d| StageResult {
            stage: d.stage,
            task: d.task.clone(),
            row: d.row.row.clone(),
            samples: d.row.samples.clone(),
        }));
        let failure = messages(&self.fail)
            .into_iter()
            .min_by_key(|(t, _)| *t)
            .map(|(_, f)| f);
        let skipped = messages(&self.skip).into_iter().map(|(_, s)| s).collect();
        let mut summarized: BTreeMap<usize, Summarized> = BTreeMap::new();
        for (_, s) in messages(&self.summarized) {
            let total = summarized.entry(s.worker).or_insert(Summarized {
                worker: s.worker,
                slices: 0,
                points: 0,
            });
            total.slices += s.slices;
            total.points += s.points;
        }
        RunOutcome {
            stages,
            done,
            skipped,
            failure,
            summarized,
        }
    }
}

/// What every worker builds its graph from.
struct Graph<'a, E> {
    spec: &'a RunSpec<E>,
    sinks: &'a Arc<Sinks>,
    /// The stages the checkpoint holds.
    done_before: &'a [StageResult],
    halt: &'a Arc<AtomicBool>,
    /// This worker's index.
    index: usize,
}

/// The inputs a worker's feeder fills: episodes and the tasks they belong to.
type GraphInputs<'a> = (
    &'a mut InputHandle<TaskRound, CapacityContainerBuilder<Vec<Episode>>>,
    &'a mut InputHandle<TaskRound, CapacityContainerBuilder<Vec<Task>>>,
);

impl<E: TextEncoder + 'static> Graph<'_, E> {
    /// The design card in `scope`: encode, replay, train with its two feedback edges (the
    /// knowledge snapshots and the rows of R), latent, knowledge, evaluate, the sinks and the
    /// captures; `state` is the learner's on worker 0 (None elsewhere, or when it could not be
    /// set up). `probe` follows the written checkpoints.
    fn build<'s>(
        &self,
        scope: Scope<'s, TaskRound>,
        state: Option<LearnerState<E>>,
        tx: WorkerSenders,
        (episodes_in, tasks_in): GraphInputs<'_>,
        probe: &ProbeHandle<TaskRound>,
    ) {
        let spec = self.spec;
        let (model, space, buffer, components, resume) = match state {
            Some(s) => (Some(s.model), s.space, s.replay, s.components, s.resume),
            None => (None, None, ReplayBuffer::default(), None, None),
        };
        // What the checkpoint sink holds of the knowledge space before the first update.
        let initial_knowledge = space.as_ref().map(knowledge_state);
        let knowledge = spec.space.is_some();
        let (samples, rejected) = scope.input_from(episodes_in).encode(spec.chunk);
        let replay = samples.replay(
            scope.input_from(tasks_in),
            ReplayStage {
                buffer,
                schedule: spec.trainer.schedule,
                knowledge,
                seed: spec.trainer.seed,
            },
        );
        let (updates_handle, updates_back) = scope.feedback::<Vec<KnowledgeUpdate>>(1);
        let (rows_handle, rows_back) = scope.feedback::<Vec<EvalRow>>(1);
        let train = replay.plans.train(
            updates_back,
            rows_back,
            TrainStage {
                model,
                cfg: spec.trainer,
                knowledge,
                seen: self.done_before.iter().map(|s| s.task.clone()).collect(),
                evaluate_on: spec.evaluate_on.clone(),
                components,
                inspect: spec.inspect,
                stop: Arc::clone(self.halt),
                resume,
            },
        );
        let (latents, latent_failures) = train
            .latents
            .encode_latents(spec.space == Some(SpaceKind::TasksAndSkills));
        let space = match space {
            Some(s) => s,
            None => empty_space(spec),
        };
        let KnowledgeStreams {
            updates,
            failures: knowledge_failures,
            summarized,
        } = latents.fit_knowledge(space);
        summarized.capture_into(tx.summarized);
        updates.clone().connect_loop(updates_handle);
        let (rows, eval_failures) = train.evaluations.evaluate(EvalStage {
            scorer: if self.index == 0 {
                (spec.scorer)()
            } else {
                None
            },
            on_task: self.sinks.progress.eval_callback(),
        });
        rows.clone().connect_loop(rows_handle);
        rerun_sink(self.sinks, &train.steps, &updates, &train.done, &rows);
        self.sinks.progress.steps_sink(&train.steps);
        let checkpointed = checkpoint_sink(
            self.sinks,
            self.done_before,
            initial_knowledge,
            (&train.done, &train.checkpoints, &train.steps),
            &replay.saved,
            &updates,
        );
        let failures = replay
            .failures
            .map(StageError::from)
            .concat(train.failures.map(StageError::from))
            .concat(latent_failures.map(StageError::from))
            .concat(knowledge_failures.map(StageError::from))
            .concat(eval_failures.map(StageError::from))
            .concat(checkpointed.failures);
        let halt = Arc::clone(self.halt);
        failures
            .inspect(move |_| halt.store(true, Ordering::SeqCst))
            .capture_into(tx.fail);
        rejected.capture_into(tx.skip);
        train.done.capture_into(tx.done);
        checkpointed.done.probe_with(probe);
    }
}

/// Joins the workers. Dropping the guards joins timely's network threads, which panic when a
/// process of the cluster went away: that becomes an error (the last checkpoint stands).
fn join_workers(guards: WorkerGuards<()>, cluster: &Cluster) -> anyhow::Result<()> {
    let joined = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
        guards
            .join()
            .into_iter()
            .collect::<Result<Vec<()>, String>>()
    }));
    match joined {
        Ok(Ok(_)) => Ok(()),
        Ok(Err(e)) => anyhow::bail!("a timely worker failed: {e}"),
        Err(_) if cluster.processes() > 1 => anyhow::bail!(
            "the timely cluster lost a process (a peer exited or its connection closed); the \
             last complete checkpoint stands, and the same commands with --resume on process 0 \
             go on from it"
        ),
        Err(_) => anyhow::bail!("a timely worker panicked"),
    }
}

/// The records a captured stream delivered, with their times (the workers have finished).
fn messages<D>(rx: &mpsc::Receiver<Event<TaskRound, Vec<D>>>) -> Vec<(TaskRound, D)> {
    let mut out = Vec::new();
    for event in rx.try_iter() {
        if let Event::Messages(stamp, data) = event {
            let time = stamp.iter().next().copied().unwrap_or_default();
            out.extend(data.into_iter().map(|d| (time, d)));
        }
    }
    out
}

fn done_before_of<E>(spec: &RunSpec<E>) -> Vec<StageResult> {
    spec.restore
        .as_ref()
        .map(|r| r.stages.clone())
        .unwrap_or_default()
}
