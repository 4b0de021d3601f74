//! The `train` stage: Algorithm 2's optimisation steps, task after task, synchronous with the
//! knowledge space through the dataflow's feedback edge.
//!
//! It owns the policy ([`PolicyModel`]) and the optimiser. For each task's plan (from
//! `replay`, at time (position, 0)) it re-seeds torch from (seed, task), builds AdamW afresh
//! and takes the plan's steps. After an update step (every `N_dp` steps while below `N_max`)
//! it emits a [`LatentRequest`] at (position, r) lending the model to `latent`, moves its
//! capabilities to (position, r + 1) and takes no further step until round r's
//! [`KnowledgeUpdate`] has come back on the feedback edge (at (position, r + 1)); it then
//! installs the new priors and goes on. After the last step it lends the model to `evaluate`
//! the same way and, once the row of R is back, emits the task's [`TaskDone`] (its log, its
//! row, the policy's bytes for the checkpoint) and drops the task's capabilities, so the
//! frontier passes the task only when everything about it is known: a consistent cut.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::Path;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stellar_data::{Task, TaskRound, position_of, round_seed, step_seed, task_round};
use stellar_eval::{EvalRequest, EvalRow};
use stellar_knowledge::KnowledgeSnapshot;
use stellar_memovb::KnowledgeUpdate;
use stellar_policy::{LossDict, Policy, TextEncoder};
use stellar_replay::{BatchSchedule, ChunkSample, TaskPlan};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::Capability;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

use crate::adamw::{AdamW, AdamWConfig};
use crate::batch::training_batch;
use crate::error::{Error, Result};
use crate::lora::{LoraAdapters, LoraConfig};
use crate::model::{Inspection, PolicyModel};
use crate::schedule::LrSchedule;

/// The trainer's schedule and optimiser (paper Algorithm 2 and its hyperparameter table):
/// Stellar's `[train]` table. Its schedule's keys sit in the table itself
/// (`train.steps_per_task`, ...); the flattened schedule means serde cannot refuse unknown
/// keys here, so a reader that wants that checks the keys itself (Stellar's configuration
/// does).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainerConfig {
    /// Steps, batch size and the knowledge updates' timing.
    #[serde(flatten)]
    pub schedule: BatchSchedule,
    /// AdamW learning rate (the peak of [`LrSchedule`]).
    pub lr: f64,
    /// The rate over each task: warm-up and decay (default: constant `lr`).
    #[serde(flatten)]
    pub lr_schedule: LrSchedule,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Global gradient-norm clip (0 disables it; default 1).
    #[serde(default = "default_grad_clip")]
    pub grad_clip: f64,
    /// Fraction of each finished task kept for replay (paper: 1%).
    pub replay_fraction: f64,
    /// Torch intra-op threads of the process that trains (0: torch's default), applied by
    /// whoever starts the training (`tch::set_num_threads`). On a 2-core machine shared with
    /// the simulator, one thread is fastest.
    #[serde(default)]
    pub torch_threads: usize,
    /// LoRA adapters (`[train.lora]`; rank 0, the default: none): from the second task on
    /// only the adapters of the linear weights learn, merged after each task ([`crate::lora`]).
    #[serde(default, skip_serializing_if = "LoraConfig::is_off")]
    pub lora: LoraConfig,
    /// The run's seed (each task's streams are seeded from it and the task).
    #[serde(default)]
    pub seed: u64,
    /// Inside a task, a checkpoint every this many optimisation steps as well (0: at task
    /// boundaries only). Results do not depend on it: the random streams are re-seeded at
    /// every step whether or not a checkpoint is taken.
    #[serde(default)]
    pub checkpoint_every: usize,
}

fn default_grad_clip() -> f64 {
    1.0
}

impl TrainerConfig {
    /// Checks every field; `knowledge` says whether the variant fits a knowledge space (then
    /// it must be fitted at least once per task). Errors name the configuration key
    /// (`train.lr`, ...).
    pub fn validate(&self, knowledge: bool) -> Result<()> {
        self.schedule.validate(knowledge)?;
        let bad = |key: &'static str, v: f64, why: &str| {
            Err(Error::Config {
                key,
                value: v.to_string(),
                reason: why.to_string(),
            })
        };
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("train.lr", self.lr, "must be a finite number > 0");
        }
        self.lr_schedule.validate(self.schedule.steps_per_task)?;
        for (key, v) in [
            ("train.weight_decay", self.weight_decay),
            ("train.grad_clip", self.grad_clip),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, v, "must be a finite number >= 0");
            }
        }
        if !(0.0..=1.0).contains(&self.replay_fraction) {
            return bad(
                "train.replay_fraction",
                self.replay_fraction,
                "must be in [0, 1]",
            );
        }
        Ok(())
    }
}

/// One optimisation step, for logs and progress bars.
#[derive(Debug, Clone, Copy)]
pub struct StepLog {
    /// Task index.
    pub task: usize,
    /// Step within the task (0-based).
    pub step: usize,
    /// Loss terms.
    pub loss: LossDict,
    /// Knowledge components after this step (None without a knowledge space).
    pub components: Option<usize>,
}

/// What learning one task did.
#[derive(Debug, Clone, Default)]
pub struct TaskLog {
    /// Steps run.
    pub steps: usize,
    /// Mean loss terms over the last tenth of the steps.
    pub final_loss: LossDict,
    /// The knowledge-space updates, in order.
    pub knowledge: Vec<KnowledgeUpdate>,
    /// TS-Stellar: the skill mixture each knowledge update installed as the skill prior (the
    /// task's HDP group), in the order of `knowledge`; empty for the other variants.
    pub skill_priors: Vec<KnowledgeSnapshot>,
    /// Wall time of the optimisation steps, knowledge updates included.
    pub train_time: Duration,
    /// Wall time of the knowledge updates (encoding and fitting; part of `train_time`).
    pub knowledge_time: Duration,
    /// Replay samples after the task.
    pub replay_len: usize,
}

/// Where a task's optimisation stands inside the task: what a checkpoint taken between two
/// of its steps holds besides the policy and the optimiser's moments.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TaskProgress {
    /// The next step to take (steps `0..next_step` are done).
    pub next_step: usize,
    /// Knowledge updates done in the task (= the next round).
    pub next_update: usize,
    /// Loss terms of the done steps of the task's last tenth (for the task's mean loss).
    pub tail: Vec<LossDict>,
    /// Training wall time so far, seconds.
    pub train_secs: f64,
    /// Knowledge-update wall time so far, seconds.
    pub knowledge_secs: f64,
}

/// A checkpoint inside a task, from `train`: the policy, the optimiser and the progress.
#[derive(Debug, Clone)]
pub struct TaskCheckpoint {
    /// Position in the stream.
    pub stage: usize,
    /// The task.
    pub task: Task,
    /// How far the task is.
    pub progress: TaskProgress,
    /// The policy's parameters (safetensors bytes).
    pub policy: Arc<Vec<u8>>,
    /// AdamW's moments and step count (safetensors bytes).
    pub optimizer: Arc<Vec<u8>>,
}

/// A task to pick up where a checkpoint inside it left off.
#[derive(Debug, Clone)]
pub struct TaskResume {
    /// Position in the stream of the task.
    pub stage: usize,
    /// How far it was.
    pub progress: TaskProgress,
    /// AdamW's state ([`TaskCheckpoint::optimizer`]).
    pub optimizer: Vec<u8>,
    /// The file it came from (for errors).
    pub optimizer_path: std::path::PathBuf,
}

/// What a task's steps update: every trainable variable, or LoRA adapters on the linear
/// weights.
enum Optimiser {
    Full(AdamW),
    Lora(LoraAdapters),
}

impl Optimiser {
    fn set_lr(&mut self, lr: f64) {
        match self {
            Optimiser::Full(o) => o.set_lr(lr),
            Optimiser::Lora(l) => l.set_lr(lr),
        }
    }

    fn backward_step(&mut self, loss: &tch::Tensor, max_norm: f64) -> Result<()> {
        match self {
            Optimiser::Full(o) => o.backward_step(loss, max_norm),
            Optimiser::Lora(l) => l.backward_step(loss, max_norm),
        }
    }

    fn state_bytes(&self, path: &Path) -> Result<Vec<u8>> {
        match self {
            Optimiser::Full(o) => o.state_bytes(path),
            Optimiser::Lora(l) => l.state_bytes(path),
        }
    }

    fn load_state(&mut self, bytes: &[u8], path: &Path) -> Result<()> {
        match self {
            Optimiser::Full(o) => o.load_state(bytes, path),
            Optimiser::Lora(l) => l.load_state(bytes, path),
        }
    }
}

/// One task's optimisation: AdamW (fresh at the task's start; over LoRA adapters from the
/// second task on when `train.lora` sets a rank) and the record of its steps.
pub struct TaskTraining {
    opt: Optimiser,
    lr: f64,
    lr_schedule: LrSchedule,
    steps: usize,
    seed: u64,
    grad_clip: f64,
    tail_from: usize,
    tail: Vec<LossDict>,
    log: TaskLog,
    started: Instant,
    /// Time spent before a resume (in the interrupted run).
    before: Duration,
}

impl TaskTraining {
    /// Starts a task whose own samples are `own`: merges them into the policy's normalisation
    /// statistics (when it normalises) and builds AdamW afresh (every task starts from state a
    /// checkpoint holds).
    pub fn start<E: TextEncoder>(
        model: &mut PolicyModel<E>,
        cfg: &TrainerConfig,
        own: &[ChunkSample],
        stage: usize,
    ) -> Result<Self> {
        model.observe_normalization(own)?;
        Ok(Self::fresh(model, cfg, stage))
    }

    fn fresh<E: TextEncoder>(
        model: &mut PolicyModel<E>,
        cfg: &TrainerConfig,
        stage: usize,
    ) -> Self {
        // LoRA's base weights are the live ones, not the EMA's.
        model.policy_mut().set_training(true);
        let adamw = AdamWConfig::new(cfg.lr, cfg.weight_decay);
        let vs = model.policy().var_store();
        let opt = if cfg.lora.is_off() || stage == 0 {
            Optimiser::Full(AdamW::new(vs, adamw))
        } else {
            let seed = step_seed(cfg.seed, stage, usize::MAX);
            Optimiser::Lora(LoraAdapters::new(vs, cfg.lora, adamw, seed))
        };
        let steps = cfg.schedule.steps_per_task;
        Self {
            opt,
            lr: cfg.lr,
            lr_schedule: cfg.lr_schedule,
            steps,
            seed: cfg.seed,
            grad_clip: cfg.grad_clip,
            tail_from: steps.saturating_sub(steps / 10 + 1),
            tail: Vec::new(),
            log: TaskLog::default(),
            started: Instant::now(),
            before: Duration::ZERO,
        }
    }

    /// Picks a task up from a checkpoint inside it: the optimiser's moments and step count,
    /// the loss tail and the times so far (the policy, with the normalisation the task
    /// started with, and the knowledge space are restored by their owners).
    pub fn resume<E: TextEncoder>(
        model: &mut PolicyModel<E>,
        cfg: &TrainerConfig,
        resume: &TaskResume,
    ) -> Result<Self> {
        let mut t = Self::fresh(model, cfg, resume.stage);
        t.opt
            .load_state(&resume.optimizer, &resume.optimizer_path)?;
        let p = &resume.progress;
        t.tail = p.tail.clone();
        t.log.steps = p.next_step;
        t.log.knowledge_time = Duration::from_secs_f64(p.knowledge_secs);
        t.before = Duration::from_secs_f64(p.train_secs);
        Ok(t)
    }

    /// The progress record of a checkpoint taken before step `next_step`.
    pub fn progress(&self, next_step: usize, next_update: usize) -> TaskProgress {
        TaskProgress {
            next_step,
            next_update,
            tail: self.tail.clone(),
            train_secs: (self.before + self.started.elapsed()).as_secs_f64(),
            knowledge_secs: self.log.knowledge_time.as_secs_f64(),
        }
    }

    /// The optimiser's state as safetensors bytes.
    pub fn optimizer_bytes(&self) -> Result<Vec<u8>> {
        self.opt.state_bytes(Path::new("optimizer.safetensors"))
    }

    /// One optimisation step on `batch`.
    pub fn step<E: TextEncoder>(
        &mut self,
        model: &mut PolicyModel<E>,
        task: usize,
        step: usize,
        batch: &[&ChunkSample],
    ) -> Result<LossDict> {
        // Every step's random stream from (seed, task, step) alone: a resume inside the task
        // draws what the uninterrupted run drew.
        tch::manual_seed(step_seed(self.seed, task, step) as i64);
        let cameras = model.cameras().to_vec();
        let device = model.device();
        let batch = training_batch(batch, &cameras, model.text_mut(), device)?;
        let (loss, terms) = model.policy().forward(&batch)?;
        self.opt
            .set_lr(self.lr_schedule.rate(self.lr, step, self.steps));
        if !terms.total.is_finite() {
            return Err(Error::Diverged {
                task,
                step,
                loss: terms.total,
            });
        }
        self.opt.backward_step(&loss, self.grad_clip)?;
        model.policy_mut().update_ema(step);
        stellar_data::crash_point("train-step");
        if step >= self.tail_from {
            self.tail.push(terms);
        }
        self.log.steps = step + 1;
        Ok(terms)
    }

    /// Records a knowledge update this task received (with the skill prior it installed).
    pub fn record(&mut self, update: KnowledgeUpdate, skill_prior: Option<KnowledgeSnapshot>) {
        self.log.knowledge_time += update.took;
        self.log.knowledge.push(update);
        self.log.skill_priors.extend(skill_prior);
    }

    /// The task's log.
    pub fn finish(mut self, replay_len: usize) -> TaskLog {
        self.log.final_loss = mean_loss(&self.tail);
        self.log.train_time = self.before + self.started.elapsed();
        self.log.replay_len = replay_len;
        self.log
    }
}

/// A request to encode a knowledge round's items with the lent model.
pub struct LatentRequest<E: TextEncoder> {
    /// Dataset index of the task.
    pub task: usize,
    /// The round.
    pub round: usize,
    /// The step it follows.
    pub step: usize,
    /// The seed of memoVB's moves for the task.
    pub moves_seed: u64,
    /// The task's plan; `update` indexes its knowledge updates.
    pub plan: Arc<TaskPlan>,
    /// Which of the plan's updates.
    pub update: usize,
    /// The model, lent until the round's snapshot is back.
    pub model: Rc<RefCell<PolicyModel<E>>>,
}

impl<E: TextEncoder> Clone for LatentRequest<E> {
    fn clone(&self) -> Self {
        Self {
            task: self.task,
            round: self.round,
            step: self.step,
            moves_seed: self.moves_seed,
            plan: Arc::clone(&self.plan),
            update: self.update,
            model: Rc::clone(&self.model),
        }
    }
}

/// A task learned and evaluated.
#[derive(Debug, Clone)]
pub struct TaskDone {
    /// Position in the stream.
    pub stage: usize,
    /// The task.
    pub task: Task,
    /// The training record.
    pub log: TaskLog,
    /// Its row of R.
    pub row: EvalRow,
    /// Expert usage and predicted chunks after training (when inspection is on).
    pub inspection: Option<Inspection>,
    /// The policy's parameters after the task (safetensors bytes), for the checkpoint.
    pub policy: Arc<Vec<u8>>,
}

/// A task the trainer could not learn.
#[derive(Debug, Clone)]
pub struct TrainFailure {
    /// Position in the stream.
    pub stage: usize,
    /// The task.
    pub task: Task,
    /// What went wrong.
    pub error: Arc<Error>,
}

/// What the train stage starts from.
pub struct TrainStage<E: TextEncoder> {
    /// The policy (fresh, or restored from a checkpoint); None on the workers that do not
    /// train (they receive no plans).
    pub model: Option<Rc<RefCell<PolicyModel<E>>>>,
    /// Schedule and optimiser.
    pub cfg: TrainerConfig,
    /// Whether the variant has a knowledge space (update steps wait for its rounds).
    pub knowledge: bool,
    /// Tasks learned before this run started (a checkpoint's), in order.
    pub seen: Vec<Task>,
    /// Evaluate on these tasks instead of every task seen so far (the multitask bound).
    pub evaluate_on: Option<Vec<Task>>,
    /// Knowledge components at the start (the restored space's K).
    pub components: Option<usize>,
    /// Samples to inspect at each task's end (0: no inspection).
    pub inspect: usize,
    /// Set to stop (a signal, or a failure elsewhere in the graph): the task in training is
    /// abandoned at the next slice of steps, or while it waits for a reply (checked every
    /// 100 ms then).
    pub stop: Arc<AtomicBool>,
    /// The first task picks up from a checkpoint inside it.
    pub resume: Option<TaskResume>,
}

/// The train stage's output streams.
pub struct TrainStreams<'scope, E: TextEncoder> {
    /// Items to encode, one request per knowledge round.
    pub latents: Stream<'scope, TaskRound, Vec<LatentRequest<E>>>,
    /// Evaluations to run, one per task.
    pub evaluations: Stream<'scope, TaskRound, Vec<EvalRequest<PolicyModel<E>>>>,
    /// Every optimisation step.
    pub steps: Stream<'scope, TaskRound, Vec<StepLog>>,
    /// Every finished task.
    pub done: Stream<'scope, TaskRound, Vec<TaskDone>>,
    /// Tasks that failed (the trainer stops at the first).
    pub failures: Stream<'scope, TaskRound, Vec<TrainFailure>>,
    /// Checkpoints inside tasks (every `checkpoint_every` steps), at the round they are in.
    pub checkpoints: Stream<'scope, TaskRound, Vec<TaskCheckpoint>>,
}

/// The train stage on a stream of task plans.
pub trait Train<'scope> {
    /// Learns every planned task; `updates` and `rows` are the feedback edges that bring the
    /// knowledge snapshots and the rows of R back.
    fn train<E: TextEncoder + 'static>(
        self,
        updates: Stream<'scope, TaskRound, Vec<KnowledgeUpdate>>,
        rows: Stream<'scope, TaskRound, Vec<EvalRow>>,
        stage: TrainStage<E>,
    ) -> TrainStreams<'scope, E>;
}

enum Waiting {
    Nothing,
    Knowledge(usize),
    Evaluation,
}

const OUTPUTS: usize = 6;

struct Active {
    plan: Arc<TaskPlan>,
    stage: usize,
    round: usize,
    next_step: usize,
    next_update: usize,
    caps: [Capability<TaskRound>; OUTPUTS],
    training: TaskTraining,
    waiting: Waiting,
    inspection: Option<Inspection>,
    /// The log of an update step, sent once its update is back (it reports the new K).
    held: Option<StepLog>,
    /// The step before which the last checkpoint inside the task was taken (or resumed from).
    checkpointed: Option<usize>,
}

impl<'scope> Train<'scope> for Stream<'scope, TaskRound, Vec<TaskPlan>> {
    fn train<E: TextEncoder + 'static>(
        self,
        updates: Stream<'scope, TaskRound, Vec<KnowledgeUpdate>>,
        rows: Stream<'scope, TaskRound, Vec<EvalRow>>,
        stage: TrainStage<E>,
    ) -> TrainStreams<'scope, E> {
        let scope = self.scope();
        let mut builder = OperatorBuilder::new("Train".to_owned(), scope);
        // A long stretch of steps yields every slice, so step logs reach the sinks while the
        // task trains; the activator brings the operator back.
        let activator = scope.activator_for(builder.operator_info().address);
        let mut plans_in = builder.new_input(self, Pipeline);
        let mut updates_in = builder.new_input(updates, Pipeline);
        let mut rows_in = builder.new_input(rows, Pipeline);
        let (latents_out, latents) = builder.new_output::<Vec<LatentRequest<E>>>();
        let (evals_out, evaluations) = builder.new_output::<Vec<EvalRequest<PolicyModel<E>>>>();
        let (steps_out, steps) = builder.new_output::<Vec<StepLog>>();
        let (done_out, done) = builder.new_output::<Vec<TaskDone>>();
        let (fail_out, failures) = builder.new_output::<Vec<TrainFailure>>();
        let (ckpt_out, checkpoints) = builder.new_output::<Vec<TaskCheckpoint>>();
        let mut latents_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<LatentRequest<E>>>>::from(latents_out);
        let mut evals_out = OutputBuilder::<
            _,
            CapacityContainerBuilder<Vec<EvalRequest<PolicyModel<E>>>>,
        >::from(evals_out);
        let mut steps_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<StepLog>>>::from(steps_out);
        let mut done_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<TaskDone>>>::from(done_out);
        let mut fail_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<TrainFailure>>>::from(fail_out);
        let mut ckpt_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<TaskCheckpoint>>>::from(ckpt_out);
        let TrainStage {
            model,
            cfg,
            knowledge,
            mut seen,
            evaluate_on,
            mut components,
            inspect,
            stop,
            mut resume,
        } = stage;
        builder.build(move |_| {
            let mut queue: BTreeMap<TaskRound, (Arc<TaskPlan>, [Capability<TaskRound>; OUTPUTS])> =
                BTreeMap::new();
            let mut active: Option<Active> = None;
            let mut failed = false;
            move |_frontiers| {
                let mut lat_s = latents_out.activate();
                let mut eval_s = evals_out.activate();
                let mut step_s = steps_out.activate();
                let mut done_s = done_out.activate();
                let mut fail_s = fail_out.activate();
                let mut ckpt_s = ckpt_out.activate();
                let ports = [
                    lat_s.output_index(),
                    eval_s.output_index(),
                    step_s.output_index(),
                    done_s.output_index(),
                    fail_s.output_index(),
                    ckpt_s.output_index(),
                ];
                plans_in.for_each_stamp(|cap, data| {
                    let Some(time) = cap.least().copied() else {
                        return;
                    };
                    for batch in data {
                        for plan in batch.drain(..) {
                            let caps = ports.map(|p| cap.delayed(&time, p));
                            queue.insert(time, (Arc::new(plan), caps));
                        }
                    }
                });
                // The feedback edges: a round's snapshot, a task's row of R.
                let mut arrived_updates = Vec::new();
                updates_in.for_each(|_, data| arrived_updates.append(data));
                let mut arrived_rows = Vec::new();
                rows_in.for_each(|_, data| arrived_rows.append(data));
                let Some(model) = model.as_ref() else {
                    // A worker that does not train: plans never come here.
                    for (_, (plan, caps)) in std::mem::take(&mut queue) {
                        emit_failure(
                            &mut fail_s,
                            &caps[4],
                            position_of(*caps[4].time()),
                            &plan.task,
                            Error::Data("this worker holds no model".into()),
                        );
                    }
                    return;
                };
                if stop.load(Ordering::SeqCst) {
                    // Abandon the task in training and everything queued: the last
                    // checkpoint stays the last complete one.
                    active = None;
                    queue.clear();
                    return;
                }
                if let Some(a) = active.as_mut() {
                    for update in arrived_updates {
                        if !matches!(a.waiting, Waiting::Knowledge(r) if r == update.round) {
                            continue;
                        }
                        let installed = model
                            .try_borrow_mut()
                            .map_err(|_| Error::Data("the model is still lent out".into()))
                            .and_then(|mut m| {
                                m.install_knowledge(
                                    &update.snapshot,
                                    update.skills.clone(),
                                    update.task,
                                )?;
                                m.training_skill_prior()
                            });
                        match installed {
                            Ok(skill_prior) => {
                                components = Some(update.snapshot.k);
                                // The update step's log reports K after its update.
                                if let Some(mut log) = a.held.take() {
                                    log.components = components;
                                    step_s.session(&a.caps[2]).give(log);
                                }
                                a.training.record(update, skill_prior);
                                a.waiting = Waiting::Nothing;
                            }
                            Err(e) => {
                                emit_failure(&mut fail_s, &a.caps[4], a.stage, &a.plan.task, e);
                                failed = true;
                            }
                        }
                    }
                }
                if failed {
                    active = None;
                }
                if let Some(row) = arrived_rows.into_iter().next_back()
                    && let Some(a) = active.take_if(|a| matches!(a.waiting, Waiting::Evaluation))
                {
                    let bytes = model
                        .try_borrow()
                        .map_err(|_| Error::Data("the model is still lent out".into()))
                        .and_then(|m| {
                            Ok(stellar_policy::checkpoint::to_bytes(
                                m.policy(),
                                Path::new("policy.safetensors"),
                            )?)
                        });
                    match bytes {
                        Ok(bytes) => {
                            let replay_len = a.plan.replay_after;
                            done_s.session(&a.caps[3]).give(TaskDone {
                                stage: a.stage,
                                task: (*a.plan.task).clone(),
                                log: a.training.finish(replay_len),
                                row,
                                inspection: a.inspection,
                                policy: Arc::new(bytes),
                            });
                        }
                        Err(e) => {
                            emit_failure(&mut fail_s, &a.caps[4], a.stage, &a.plan.task, e);
                            failed = true;
                        }
                    }
                }
                if failed {
                    // Nothing more is learned; dropping the capabilities lets the run end.
                    queue.clear();
                    return;
                }
                loop {
                    if active.is_none() {
                        let Some((&time, _)) = queue.iter().next() else {
                            break;
                        };
                        let Some((plan, mut caps)) = queue.remove(&time) else {
                            break;
                        };
                        let stage = position_of(time);
                        let picked_up = resume.take_if(|r| r.stage == stage);
                        let started = model
                            .try_borrow_mut()
                            .map_err(|_| Error::Data("the model is still lent out".into()))
                            .and_then(|mut m| match &picked_up {
                                Some(r) => TaskTraining::resume(&mut m, &cfg, r),
                                None => {
                                    TaskTraining::start(&mut m, &cfg, plan.own_samples(), stage)
                                }
                            });
                        match started {
                            Ok(training) => {
                                seen.push((*plan.task).clone());
                                let (next_step, next_update) =
                                    picked_up.as_ref().map_or((0, 0), |r| {
                                        (r.progress.next_step, r.progress.next_update)
                                    });
                                // A resumed task is in the round it was checkpointed in.
                                let now = task_round(stage, next_update);
                                caps.iter_mut().for_each(|c| c.downgrade(&now));
                                active = Some(Active {
                                    plan,
                                    stage,
                                    round: next_update,
                                    next_step,
                                    next_update,
                                    caps,
                                    training,
                                    waiting: Waiting::Nothing,
                                    inspection: None,
                                    held: None,
                                    checkpointed: picked_up.map(|r| r.progress.next_step),
                                });
                            }
                            Err(e) => {
                                emit_failure(
                                    &mut fail_s,
                                    &caps[4],
                                    position_of(time),
                                    &plan.task,
                                    e,
                                );
                                failed = true;
                                queue.clear();
                                return;
                            }
                        }
                    }
                    let Some(a) = active.as_mut() else { break };
                    if !matches!(a.waiting, Waiting::Nothing) {
                        // A reply is due; look at the stop flag now and then meanwhile.
                        activator.activate_after(Duration::from_millis(100));
                        break;
                    }
                    match run_steps(a, model, &cfg, knowledge, components, inspect) {
                        Ok(Next::Steps(logs)) => {
                            step_s.session(&a.caps[2]).give_iterator(logs.into_iter());
                            activator.activate();
                            break;
                        }
                        Ok(Next::Checkpoint(logs)) => {
                            step_s.session(&a.caps[2]).give_iterator(logs.into_iter());
                            a.checkpointed = Some(a.next_step);
                            match task_checkpoint(a, model) {
                                Ok(c) => ckpt_s.session(&a.caps[5]).give(c),
                                Err(e) => {
                                    emit_failure(&mut fail_s, &a.caps[4], a.stage, &a.plan.task, e);
                                    active = None;
                                    failed = true;
                                    queue.clear();
                                    return;
                                }
                            }
                            activator.activate();
                            break;
                        }
                        Ok(Next::Round(mut logs, update_step)) => {
                            a.held = logs.pop();
                            step_s.session(&a.caps[2]).give_iterator(logs.into_iter());
                            let task = a.plan.task.index;
                            lat_s.session(&a.caps[0]).give(LatentRequest {
                                task,
                                round: a.round,
                                step: update_step,
                                moves_seed: round_seed(cfg.seed, task, a.next_update),
                                plan: Arc::clone(&a.plan),
                                update: a.next_update,
                                model: Rc::clone(model),
                            });
                            a.waiting = Waiting::Knowledge(a.round);
                            a.next_update += 1;
                            a.round += 1;
                            let next = task_round(a.stage, a.round);
                            a.caps.iter_mut().for_each(|c| c.downgrade(&next));
                        }
                        Ok(Next::Evaluate(logs)) => {
                            step_s.session(&a.caps[2]).give_iterator(logs.into_iter());
                            let tasks = evaluate_on.clone().unwrap_or_else(|| seen.clone());
                            eval_s.session(&a.caps[1]).give(EvalRequest {
                                stage: a.stage,
                                learned: (*a.plan.task).clone(),
                                tasks,
                                policy: Rc::clone(model),
                            });
                            a.waiting = Waiting::Evaluation;
                            a.round += 1;
                            let next = task_round(a.stage, a.round);
                            a.caps.iter_mut().for_each(|c| c.downgrade(&next));
                        }
                        Err(e) => {
                            emit_failure(&mut fail_s, &a.caps[4], a.stage, &a.plan.task, e);
                            active = None;
                            failed = true;
                            queue.clear();
                            return;
                        }
                    }
                }
            }
        });
        TrainStreams {
            latents,
            evaluations,
            steps,
            done,
            failures,
            checkpoints,
        }
    }
}

enum Next {
    /// Steps taken, more to come in this activation.
    Steps(Vec<StepLog>),
    /// Steps taken up to an update step (the step given): the round's latents are due.
    Round(Vec<StepLog>, usize),
    /// Every step taken (and the inspection made): the evaluation is due.
    Evaluate(Vec<StepLog>),
    /// Steps taken up to a checkpoint inside the task (before step `next_step`).
    Checkpoint(Vec<StepLog>),
}

/// The checkpoint of the active task before its next step.
fn task_checkpoint<E: TextEncoder>(
    a: &Active,
    model: &Rc<RefCell<PolicyModel<E>>>,
) -> Result<TaskCheckpoint> {
    let m = model
        .try_borrow()
        .map_err(|_| Error::Data("the model is still lent out".into()))?;
    let policy = stellar_policy::checkpoint::to_bytes(m.policy(), Path::new("policy.safetensors"))?;
    Ok(TaskCheckpoint {
        stage: a.stage,
        task: (*a.plan.task).clone(),
        progress: a.training.progress(a.next_step, a.next_update),
        policy: Arc::new(policy),
        optimizer: Arc::new(a.training.optimizer_bytes()?),
    })
}

/// Runs the active task's steps up to its next update step, its end, or the end of a slice.
fn run_steps<E: TextEncoder>(
    a: &mut Active,
    model: &Rc<RefCell<PolicyModel<E>>>,
    cfg: &TrainerConfig,
    knowledge: bool,
    components: Option<usize>,
    inspect: usize,
) -> Result<Next> {
    const SLICE: usize = 64;
    let mut m = model
        .try_borrow_mut()
        .map_err(|_| Error::Data("the model is still lent out".into()))?;
    let steps = cfg.schedule.steps_per_task;
    let task = a.plan.task.index;
    let mut logs = Vec::new();
    while a.next_step < steps {
        let step = a.next_step;
        let every = cfg.checkpoint_every;
        if every > 0 && step > 0 && step.is_multiple_of(every) && a.checkpointed != Some(step) {
            return Ok(Next::Checkpoint(logs));
        }
        let batch = a.plan.batch(step);
        let loss = a.training.step(&mut m, task, step, &batch)?;
        a.next_step += 1;
        logs.push(StepLog {
            task,
            step,
            loss,
            components: knowledge.then_some(components.unwrap_or(0)),
        });
        if knowledge && cfg.schedule.is_update(step) {
            return Ok(Next::Round(logs, step));
        }
        if logs.len() >= SLICE && a.next_step < steps {
            return Ok(Next::Steps(logs));
        }
    }
    if inspect > 0 {
        let own = a.plan.own_samples();
        let n = inspect.min(own.len());
        let picked: Vec<&ChunkSample> = (0..n).map(|i| &own[i * own.len() / n]).collect();
        a.inspection = Some(m.inspect(&picked, task as u64)?);
    }
    Ok(Next::Evaluate(logs))
}

fn emit_failure(
    fail_s: &mut timely::dataflow::operators::generic::OutputBuilderSession<
        '_,
        TaskRound,
        CapacityContainerBuilder<Vec<TrainFailure>>,
    >,
    cap: &Capability<TaskRound>,
    stage: usize,
    task: &Task,
    error: Error,
) {
    fail_s.session(cap).give(TrainFailure {
        stage,
        task: task.clone(),
        error: Arc::new(error),
    });
}

fn mean_loss(terms: &[LossDict]) -> LossDict {
    let n = terms.len().max(1) as f64;
    let mut m = LossDict::default();
    for t in terms {
        m.total += t.total / n;
        m.sm += t.sm / n;
        m.bal += t.bal / n;
        m.recon_lang += t.recon_lang / n;
        m.recon_obs += t.recon_obs / n;
        m.kl += t.kl / n;
    }
    m
}
