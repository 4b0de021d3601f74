//! The `knowledge` stage: the knowledge space's updates (memoVB's local and global steps and
//! its birth / merge / delete moves; TS-Stellar's skill HDP), with the global statistics of
//! the published snapshot summed by the differential `memo_stats` collection.
//!
//! ```text
//!  latents --> fit --- changed batches' slices (points, responsibilities) ---> summarize
//!               |                                          (slice owners, every process)
//!               |                          SS_old[b, s] out, SS_new[b, s] in  |
//!               |                                                             v
//!               +-- round (task, version, K, skills, state) --> publish <-- memo_stats
//!                                                                  |
//!                                                       versioned snapshot
//! ```
//!
//! `fit` owns the knowledge space ([`KnowledgeSpace`]): it runs where the latents arrive (the
//! worker that trains) and updates the space with a round's latents (memoVB's sequential laps,
//! bnpy's algorithm). Every batch the round changed leaves it as fixed slices of points and
//! responsibilities ([`crate::summarize`]); each slice's owner, on whichever process of the
//! timely cluster, summarises it and emits the retraction of its old statistics and the new
//! ones, in fixed point. `memo_stats` (the collection of [`crate::MemoStats`]) sums them by
//! statistic, sharded across all workers; `publish` decodes the sum once the round is complete
//! and runs the global step on it. So the snapshot the policy trains against is the
//! collection's: a change of its input changes the snapshot, and it is the same bits on any
//! number of workers and processes.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use differential_dataflow::AsCollection;
use ndarray::Array2;
use stellar_data::TaskRound;
use stellar_knowledge::{
    KnowledgeSnapshot, KnowledgeSpace, MemoVbState, SkillKnowledge, SkillState,
};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::{Exchange, Pipeline};
use timely::dataflow::operators::Capability;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;
use timely::dataflow::operators::generic::operator::Operator;
use timely::dataflow::operators::vec::Map;
use timely::dataflow::operators::{Concat, Exchange as _, OkErr};

use crate::error::Error;
use crate::fixed::StatKey;
use crate::operator::{BatchId, MemoStats};
use crate::publish::snapshot_from_total;
use crate::summarize::{SLICE_ROWS, SliceWork, Summarized, slices_of, summarize};

/// One round's latents, encoded by the VAE of that moment.
#[derive(Debug, Clone)]
pub struct RoundLatents {
    /// Dataset index of the task.
    pub task: usize,
    /// The task's knowledge round (0-based).
    pub round: usize,
    /// The optimisation step after which the latents were encoded.
    pub step: usize,
    /// Seed of memoVB's moves for this task (used when its first round starts).
    pub moves_seed: u64,
    /// Task-level latents, `n x D`.
    pub z_task: Arc<Array2<f64>>,
    /// TS-Stellar's skill latents, `n x D`.
    pub z_skill: Option<Array2<f64>>,
    /// Time the encoding took.
    pub encode_time: Duration,
}

/// The knowledge space after a round: what the trainer installs and the sinks record.
#[derive(Debug, Clone)]
pub struct KnowledgeUpdate {
    /// Dataset index of the task.
    pub task: usize,
    /// The round.
    pub round: usize,
    /// The optimisation step it followed.
    pub step: usize,
    /// The task-level snapshot, from the collection's global statistics.
    pub snapshot: KnowledgeSnapshot,
    /// TS-Stellar's skill space after the round (each task's skill mixture).
    pub skills: Option<Arc<SkillKnowledge>>,
    /// The task-level latents it was fitted to.
    pub latents: Arc<Array2<f64>>,
    /// Encoding plus fitting time.
    pub took: Duration,
    /// The whole state, for checkpoints: memoVB's and (TS-Stellar) the skill space's.
    pub state: Arc<(MemoVbState, Option<SkillState>)>,
    /// The memoVB batches holding the task's latents (what a checkpoint inside the task needs
    /// to go on replacing them).
    pub batches: std::ops::Range<usize>,
}

/// A knowledge update that failed.
#[derive(Debug, Clone)]
pub struct KnowledgeFailure {
    /// Dataset index of the task.
    pub task: usize,
    /// What went wrong.
    pub error: Arc<Error>,
}

/// The knowledge stage's outputs.
pub struct KnowledgeStreams<'scope> {
    /// The published snapshot of every round (on worker 0).
    pub updates: Stream<'scope, TaskRound, Vec<KnowledgeUpdate>>,
    /// Updates that failed (the run stops at the first).
    pub failures: Stream<'scope, TaskRound, Vec<KnowledgeFailure>>,
    /// What every worker summarised for `memo_stats` in each round, gathered on worker 0.
    pub summarized: Stream<'scope, TaskRound, Vec<Summarized>>,
}

/// What `fit` tells `publish` about a round besides the statistics.
#[derive(Debug, Clone)]
struct RoundMeta {
    task: usize,
    round: usize,
    step: usize,
    version: u64,
    k: usize,
    /// The components' ids and policy-table slots, in position order.
    ids: Vec<u64>,
    slots: Vec<Option<usize>>,
    skills: Option<Arc<SkillKnowledge>>,
    latents: Arc<Array2<f64>>,
    took: Duration,
    state: Arc<(MemoVbState, Option<SkillState>)>,
    batches: std::ops::Range<usize>,
}

/// The knowledge stage on a stream of round latents.
pub trait FitKnowledge<'scope> {
    /// Updates `space` with every round's latents and publishes the snapshot of each round,
    /// with the updates that failed (the run stops at the first) and what every worker
    /// summarised.
    ///
    /// # Examples
    ///
    /// ```
    /// use std::sync::{Arc, Mutex};
    /// use ndarray::Array2;
    /// use stellar_knowledge::{KnowledgeConfig, KnowledgeSpace, SpaceKind};
    /// use stellar_memovb::{FitKnowledge, RoundLatents};
    /// use timely::dataflow::operators::{Inspect, ToStream};
    ///
    /// let seen = Arc::new(Mutex::new(Vec::new()));
    /// let sink = Arc::clone(&seen);
    /// timely::example(move |scope| {
    ///     let z = Array2::from_shape_fn((40, 2), |(i, j)| (i % 2) as f64 * 5.0 + 0.01 * (i * 2 + j) as f64);
    ///     let latents = RoundLatents {
    ///         task: 0, round: 0, step: 0, moves_seed: 7,
    ///         z_task: Arc::new(z), z_skill: None, encode_time: Default::default(),
    ///     };
    ///     let space = KnowledgeSpace::new(KnowledgeConfig::default(), 2, SpaceKind::Tasks).unwrap();
    ///     let knowledge = vec![latents].to_stream(scope).container::<Vec<_>>().fit_knowledge(space);
    ///     knowledge.updates.inspect(move |u| sink.lock().unwrap().push(u.snapshot.k));
    /// });
    /// assert_eq!(seen.lock().unwrap().len(), 1);
    /// ```
    fn fit_knowledge(self, space: KnowledgeSpace) -> KnowledgeStreams<'scope>;

    /// [`FitKnowledge::fit_knowledge`] with a name for the dataflow graph.
    fn fit_knowledge_named(self, name: &str, space: KnowledgeSpace) -> KnowledgeStreams<'scope>;
}

impl<'scope> FitKnowledge<'scope> for Stream<'scope, TaskRound, Vec<RoundLatents>> {
    fn fit_knowledge(self, space: KnowledgeSpace) -> KnowledgeStreams<'scope> {
        self.fit_knowledge_named("Knowledge", space)
    }

    fn fit_knowledge_named(self, name: &str, space: KnowledgeSpace) -> KnowledgeStreams<'scope> {
        let cfg = space.memo().config().clone();
        let d = space.memo().d();
        let (work, meta, failures) = fit(self, name, space);
        let (stats, summarized, slice_failures) = summarize(work, name);
        // A slice that failed on any worker stops the run where the failures are read.
        let slice_failures = slice_failures.exchange(|_| 0).map(|f| KnowledgeFailure {
            task: f.task,
            error: Arc::new(Error::Timely(f.message)),
        });
        let global = stats
            .as_collection()
            .global_stats_named(&format!("MemoStats: {name}"))
            .inner;
        let updates = global.binary_frontier(
            meta,
            Exchange::new(|_: &((StatKey, i128), TaskRound, isize)| 0u64),
            Pipeline,
            &format!("Publish: {name}"),
            move |_, _| {
                // The collection's accumulated content, and changes not yet complete.
                let mut total: BTreeMap<StatKey, i128> = BTreeMap::new();
                let mut pending: Vec<((StatKey, i128), TaskRound, isize)> = Vec::new();
                let mut rounds: BTreeMap<TaskRound, (Capability<TaskRound>, RoundMeta)> =
                    BTreeMap::new();
                move |(stats_in, stats_frontier), (meta_in, meta_frontier), output| {
                    stats_in.for_each(|_, data| pending.append(data));
                    meta_in.for_each_stamp(|cap, data| {
                        let Some(cap) = cap.retain_least(output.output_index()) else {
                            return;
                        };
                        for batch in data {
                            for m in batch.drain(..) {
                                rounds.insert(*cap.time(), (cap.clone(), m));
                            }
                        }
                    });
                    while let Some((&time, _)) = rounds.iter().next() {
                        if stats_frontier.less_equal(&time) || meta_frontier.less_equal(&time) {
                            break;
                        }
                        let Some((cap, m)) = rounds.remove(&time) else {
                            break;
                        };
                        // Every change at or before this round is final: fold it in.
                        let (mut now, later): (Vec<_>, Vec<_>) =
                            pending.drain(..).partition(|(_, t, _)| *t <= time);
                        pending = later;
                        now.sort_by_key(|(_, t, _)| *t);
                        for ((key, value), _, diff) in now {
                            match diff {
                                1 => {
                                    total.insert(key, value);
                                }
                                -1 if total.get(&key) == Some(&value) => {
                                    total.remove(&key);
                                }
                                _ => {}
                            }
                        }
                        let published = snapshot_from_total(&cfg, d, m.k, m.version, &total)
                            .map(|s| s.with_identity(m.ids, m.slots))
                            .map(|snapshot| KnowledgeUpdate {
                                task: m.task,
                                round: m.round,
                                step: m.step,
                                snapshot,
                                skills: m.skills,
                                latents: m.latents,
                                took: m.took,
                                state: m.state,
                                batches: m.batches,
                            })
                            .map_err(|error| KnowledgeFailure {
                                task: m.task,
                                error: Arc::new(error),
                            });
                        output.session(&cap).give(published);
                    }
                }
            },
        );
        let (updates, unpublished) = updates
            .container::<Vec<Result<KnowledgeUpdate, KnowledgeFailure>>>()
            .ok_err(|r| r);
        KnowledgeStreams {
            updates,
            failures: failures.concat(unpublished).concat(slice_failures),
            summarized: summarized.exchange(|_| 0),
        }
    }
}

/// The `fit` operator: (the slices to summarise, round meta, failures).
#[allow(clippy::type_complexity)]
fn fit<'scope>(
    latents: Stream<'scope, TaskRound, Vec<RoundLatents>>,
    name: &str,
    mut space: KnowledgeSpace,
) -> (
    Stream<'scope, TaskRound, Vec<SliceWork>>,
    Stream<'scope, TaskRound, Vec<RoundMeta>>,
    Stream<'scope, TaskRound, Vec<KnowledgeFailure>>,
) {
    let mut builder = OperatorBuilder::new(format!("Fit: {name}"), latents.scope());
    // The latents arrive on the worker that trains; the statistics are sharded from here.
    let mut input = builder.new_input(latents, Pipeline);
    let (work_out, work) = builder.new_output::<Vec<SliceWork>>();
    let (meta_out, meta) = builder.new_output::<Vec<RoundMeta>>();
    let (fail_out, failures) = builder.new_output::<Vec<KnowledgeFailure>>();
    let mut work_out = OutputBuilder::<_, CapacityContainerBuilder<Vec<SliceWork>>>::from(work_out);
    let mut meta_out = OutputBuilder::<_, CapacityContainerBuilder<Vec<RoundMeta>>>::from(meta_out);
    let mut fail_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<KnowledgeFailure>>>::from(fail_out);
    // What was last sent out of each batch (points, responsibilities, slices), so that only
    // the batches a round changed are summarised again.
    let mut sent: Vec<(Array2<f64>, Array2<f64>, usize)> = Vec::new();
    builder.build(move |_capabilities| {
        move |_frontiers| {
            let mut work_s = work_out.activate();
            let mut meta_s = meta_out.activate();
            let mut fail_s = fail_out.activate();
            input.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                for batch in data {
                    for l in batch.drain(..) {
                        let started = Instant::now();
                        let task = l.task;
                        let result = space
                            .update(task, l.moves_seed, l.z_task.view(), l.z_skill)
                            .map_err(Error::from)
                            .map(|round| {
                                let memo = space.memo();
                                let obs = memo.config().obs;
                                let mut work = Vec::new();
                                for (b, batch) in memo.batches().iter().enumerate() {
                                    let changed = sent.get(b).is_none_or(|(x, resp, _)| {
                                        *x != batch.x || *resp != batch.resp
                                    });
                                    if changed {
                                        let before = sent.get(b).map_or(0, |s| s.2);
                                        let slices = slices_of(
                                            task,
                                            b as BatchId,
                                            obs,
                                            (batch.x.view(), batch.resp.view()),
                                            before,
                                        );
                                        let count = batch.x.nrows().div_ceil(SLICE_ROWS);
                                        work.extend(slices);
                                        let entry = (batch.x.clone(), batch.resp.clone(), count);
                                        match sent.get_mut(b) {
                                            Some(s) => *s = entry,
                                            None => sent.push(entry),
                                        }
                                    }
                                }
                                // Batches memoVB no longer has (none today) leave entirely.
                                for (b, (_, _, before)) in
                                    sent.iter().enumerate().skip(memo.batches().len())
                                {
                                    let none = ndarray::Array2::<f64>::zeros((0, memo.d()));
                                    work.extend(slices_of(
                                        task,
                                        b as BatchId,
                                        obs,
                                        (none.view(), none.view()),
                                        *before,
                                    ));
                                }
                                sent.truncate(memo.batches().len());
                                let state = Arc::new((
                                    memo.to_state(),
                                    space.skills().map(SkillKnowledge::state),
                                ));
                                (round, work, state)
                            });
                        match result {
                            Ok((round, work, state)) => {
                                let work_cap = cap.delayed(&time, work_s.output_index());
                                work_s.session(&work_cap).give_iterator(work.into_iter());
                                let meta_cap = cap.delayed(&time, meta_s.output_index());
                                meta_s.session(&meta_cap).give(RoundMeta {
                                    task,
                                    round: l.round,
                                    step: l.step,
                                    version: space.memo().version(),
                                    k: round.k,
                                    ids: space.memo().component_ids().to_vec(),
                                    slots: space.memo().component_slots().to_vec(),
                                    skills: space.skills().cloned().map(Arc::new),
                                    latents: l.z_task,
                                    took: l.encode_time + started.elapsed(),
                                    state,
                                    batches: round.batches,
                                });
                            }
                            Err(error) => {
                                let fail_cap = cap.delayed(&time, fail_s.output_index());
                                fail_s.session(&fail_cap).give(KnowledgeFailure {
                                    task,
                                    error: Arc::new(error),
                                });
                            }
                        }
                    }
                }
            });
        }
    });
    (work, meta, failures)
}
