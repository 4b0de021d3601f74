//! The `replay` stage: a task's samples in, its [`TaskPlan`] out (every batch and knowledge
//! item drawn, replay mixed in), and the replay buffer after the task for checkpoints.
//!
//! It owns the replay buffer and its random stream. It runs on one worker: samples from every
//! worker are exchanged to it, and a task is complete when the frontier of both inputs has
//! passed the task's round 0 (the source has closed the task).

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Task, TaskRound, task_seed};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::Capability;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

use crate::buffer::ReplayBuffer;
use crate::error::Error;
use crate::plan::{BatchSchedule, TaskPlan};
use crate::sample::ChunkSample;

/// What the replay stage starts from.
#[derive(Debug, Clone)]
pub struct ReplayStage {
    /// The buffer (empty, or restored from a checkpoint).
    pub buffer: ReplayBuffer,
    /// When batches and knowledge items are drawn.
    pub schedule: BatchSchedule,
    /// Whether the variant has a knowledge space (draws update items).
    pub knowledge: bool,
    /// The run's seed: task `t`'s draws come from `task_seed(seed, t)`.
    pub seed: u64,
}

/// The replay buffer after a task (what a checkpoint at the task's end keeps).
#[derive(Debug, Clone)]
pub struct ReplaySaved {
    /// Dataset index of the task just stored.
    pub task: usize,
    /// The buffer after the task.
    pub buffer: Arc<ReplayBuffer>,
    /// The buffer before the task (what a checkpoint inside the task holds: a resume draws
    /// the task's plan from it again).
    pub before: Arc<ReplayBuffer>,
}

/// A task the replay stage could not plan.
#[derive(Debug, Clone)]
pub struct ReplayFailure {
    /// Dataset index of the task.
    pub task: usize,
    /// What went wrong.
    pub error: Arc<Error>,
}

/// The replay stage's output streams.
pub struct ReplayStreams<'scope> {
    /// One plan per complete task, at (position, 0).
    pub plans: Stream<'scope, TaskRound, Vec<TaskPlan>>,
    /// The buffer after each task.
    pub saved: Stream<'scope, TaskRound, Vec<ReplaySaved>>,
    /// Tasks that could not be planned (e.g. every episode rejected).
    pub failures: Stream<'scope, TaskRound, Vec<ReplayFailure>>,
}

/// The replay stage on a stream of samples.
pub trait Replay<'scope> {
    /// Plans every task announced on `tasks` (one `Task` at (position, 0)) from its samples.
    ///
    /// # Examples
    ///
    /// ```
    /// use std::sync::{Arc, Mutex};
    /// use std::collections::BTreeMap;
    /// use stellar_data::{Episode, Frame, Task};
    /// use stellar_replay::{BatchSchedule, Replay, ReplayBuffer, ReplayStage, chunk_samples};
    /// use timely::dataflow::operators::{Inspect, ToStream};
    ///
    /// let task = Task { index: 0, instruction: "reach".into(), name: None };
    /// let frames = (0..20)
    ///     .map(|i| Frame {
    ///         frame_index: i, timestamp: i as f32 * 0.1, state: vec![i as f32],
    ///         action: vec![0.0], images: BTreeMap::new(),
    ///     })
    ///     .collect();
    /// let episode = Episode {
    ///     index: 0, task: task.clone(), frames, success: Some(true), metadata: BTreeMap::new(),
    /// };
    /// let samples = chunk_samples(&episode, 4).unwrap();
    /// let seen = Arc::new(Mutex::new(Vec::new()));
    /// let sink = Arc::clone(&seen);
    /// timely::example(move |scope| {
    ///     let stage = ReplayStage {
    ///         buffer: ReplayBuffer::new(0.1).unwrap(),
    ///         schedule: BatchSchedule { steps_per_task: 3, batch_size: 2, n_dp: 2, n_max: 3, k_know: 4 },
    ///         knowledge: true,
    ///         seed: 0,
    ///     };
    ///     let tasks = vec![task].to_stream(scope).container::<Vec<_>>();
    ///     let out = samples.to_stream(scope).container::<Vec<_>>().replay(tasks, stage);
    ///     out.plans.inspect(move |p| sink.lock().unwrap().push((p.batches.len(), p.updates.len())));
    /// });
    /// assert_eq!(*seen.lock().unwrap(), vec![(3, 2)]); // 3 steps; updates at steps 0 and 2
    /// ```
    fn replay(
        self,
        tasks: Stream<'scope, TaskRound, Vec<Task>>,
        stage: ReplayStage,
    ) -> ReplayStreams<'scope>;

    /// [`Replay::replay`] with a name for the dataflow graph.
    fn replay_named(
        self,
        name: &str,
        tasks: Stream<'scope, TaskRound, Vec<Task>>,
        stage: ReplayStage,
    ) -> ReplayStreams<'scope>;
}

impl<'scope> Replay<'scope> for Stream<'scope, TaskRound, Vec<ChunkSample>> {
    fn replay(
        self,
        tasks: Stream<'scope, TaskRound, Vec<Task>>,
        stage: ReplayStage,
    ) -> ReplayStreams<'scope> {
        self.replay_named("Replay", tasks, stage)
    }

    fn replay_named(
        self,
        name: &str,
        tasks: Stream<'scope, TaskRound, Vec<Task>>,
        stage: ReplayStage,
    ) -> ReplayStreams<'scope> {
        let ReplayStage {
            mut buffer,
            schedule,
            knowledge,
            seed,
        } = stage;
        let mut builder = OperatorBuilder::new(name.to_owned(), self.scope());
        let mut samples_in = builder.new_input(self, Exchange::new(|_: &ChunkSample| 0u64));
        let mut tasks_in = builder.new_input(tasks, Exchange::new(|_: &Task| 0u64));
        let (plans_out, plans) = builder.new_output::<Vec<TaskPlan>>();
        let (saved_out, saved) = builder.new_output::<Vec<ReplaySaved>>();
        let (fail_out, failures) = builder.new_output::<Vec<ReplayFailure>>();
        let mut plans_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<TaskPlan>>>::from(plans_out);
        let mut saved_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<ReplaySaved>>>::from(saved_out);
        let mut fail_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<ReplayFailure>>>::from(fail_out);
        builder.build(move |_| {
            // Per open task (by time): one capability per output, the task, its samples.
            type Open = ([Capability<TaskRound>; 3], Option<Task>, Vec<ChunkSample>);
            let mut open: BTreeMap<TaskRound, Open> = BTreeMap::new();
            let mut last_saved = Arc::new(buffer.clone());
            move |frontiers| {
                let (mut plans_s, mut saved_s, mut fail_s) = (
                    plans_out.activate(),
                    saved_out.activate(),
                    fail_out.activate(),
                );
                let ports = [
                    plans_s.output_index(),
                    saved_s.output_index(),
                    fail_s.output_index(),
                ];
                let entry = |cap: &timely::dataflow::operators::InputCapability<TaskRound>,
                             open: &mut BTreeMap<TaskRound, Open>|
                 -> Option<TaskRound> {
                    let time = *cap.least()?;
                    open.entry(time).or_insert_with(|| {
                        (ports.map(|p| cap.delayed(&time, p)), None, Vec::new())
                    });
                    Some(time)
                };
                samples_in.for_each_stamp(|cap, data| {
                    let Some(time) = entry(&cap, &mut open) else {
                        return;
                    };
                    if let Some(o) = open.get_mut(&time) {
                        for batch in data {
                            o.2.append(batch);
                        }
                    }
                });
                tasks_in.for_each_stamp(|cap, data| {
                    let Some(time) = entry(&cap, &mut open) else {
                        return;
                    };
                    if let Some(o) = open.get_mut(&time) {
                        for batch in data {
                            if let Some(t) = batch.drain(..).next_back() {
                                o.1 = Some(t);
                            }
                        }
                    }
                });
                while let Some((&time, _)) = open.iter().next() {
                    if frontiers.iter().any(|f| f.less_equal(&time)) {
                        break;
                    }
                    let Some(([plan_cap, saved_cap, fail_cap], task, samples)) = open.remove(&time)
                    else {
                        break;
                    };
                    // Samples without an announced task cannot be learned; nothing to plan.
                    let Some(task) = task else { continue };
                    let mut rng = StdRng::seed_from_u64(task_seed(seed, task.index));
                    let index = task.index;
                    match TaskPlan::draw(
                        Arc::new(task),
                        samples,
                        &mut buffer,
                        &schedule,
                        knowledge,
                        &mut rng,
                    ) {
                        Ok(plan) => {
                            plans_s.session(&plan_cap).give(plan);
                            let after = Arc::new(buffer.clone());
                            let before = std::mem::replace(&mut last_saved, Arc::clone(&after));
                            saved_s.session(&saved_cap).give(ReplaySaved {
                                task: index,
                                buffer: after,
                                before,
                            });
                        }
                        Err(error) => fail_s.session(&fail_cap).give(ReplayFailure {
                            task: index,
                            error: Arc::new(error),
                        }),
                    }
                }
            }
        });
        ReplayStreams {
            plans,
            saved,
            failures,
        }
    }
}
