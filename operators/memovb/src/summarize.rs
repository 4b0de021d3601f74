//! The `summarize` stage: each memoVB batch's sufficient statistics, summarised slice by slice
//! on the worker that owns the slice, wherever it runs in the timely cluster.
//!
//! A batch's summary is a sum over its points (counts, weighted sums, second moments, entropy
//! of the responsibilities), so it splits into fixed slices of [`SLICE_ROWS`] points. `fit`
//! sends every changed batch's slices (points and responsibilities) out; slice `s` of batch `b`
//! goes to worker `(b + s) % peers`, which summarises it, rounds it to fixed point and emits
//! the retraction of what it published for that slice before and the new statistics. The
//! slicing does not depend on the number of workers or processes, and fixed-point sums are
//! exact, so the `memo_stats` total is the same bits on one worker as on a cluster.

use std::collections::HashMap;

use ndarray::{ArrayView2, s};
use serde::{Deserialize, Serialize};
use stellar_data::TaskRound;
use stellar_knowledge::{ObsKind, Summary};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

use crate::error::{Error, Result};
use crate::fixed::{StatKey, encode};
use crate::operator::BatchId;

/// Points per slice of a batch (the unit of work one worker summarises).
pub const SLICE_ROWS: usize = 128;

/// One slice of a memoVB batch to summarise: its points and their responsibilities, row-major.
/// No rows: the slice no longer exists (its batch shrank), so its statistics are retracted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SliceWork {
    /// Dataset index of the task whose round produced it (for failures).
    pub task: usize,
    /// The memoVB batch.
    pub batch: BatchId,
    /// The slice within the batch (rows `slice * SLICE_ROWS ..`).
    pub slice: u32,
    /// The observation model the statistics are for.
    pub obs: ObsKind,
    /// Points in the slice.
    pub rows: usize,
    /// Dimension of a point.
    pub d: usize,
    /// Components (columns of the responsibilities).
    pub k: usize,
    /// Points, `rows x d`.
    pub x: Vec<f64>,
    /// Responsibilities, `rows x k`.
    pub resp: Vec<f64>,
}

/// What one worker summarised in one round (to show where the statistics came from).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Summarized {
    /// The timely worker (global index).
    pub worker: usize,
    /// Slices it summarised.
    pub slices: u64,
    /// Points in them.
    pub points: u64,
}

/// A slice that could not be summarised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SliceFailure {
    /// Dataset index of the task.
    pub task: usize,
    /// What went wrong.
    pub message: String,
}

/// The slices of batch `b` (points `x`, responsibilities `resp`), then empty slices for any
/// of the `before` slices it had that it no longer has.
pub fn slices_of(
    task: usize,
    b: BatchId,
    obs: ObsKind,
    (x, resp): (ArrayView2<f64>, ArrayView2<f64>),
    before: usize,
) -> Vec<SliceWork> {
    let (n, d, k) = (x.nrows(), x.ncols(), resp.ncols());
    let count = n.div_ceil(SLICE_ROWS);
    let mut out: Vec<SliceWork> = (0..count)
        .map(|s| {
            let rows = s * SLICE_ROWS..((s + 1) * SLICE_ROWS).min(n);
            SliceWork {
                task,
                batch: b,
                slice: s as u32,
                obs,
                rows: rows.len(),
                d,
                k,
                x: x.slice(s![rows.clone(), ..]).iter().copied().collect(),
                resp: resp.slice(s![rows, ..]).iter().copied().collect(),
            }
        })
        .collect();
    out.extend((count..before).map(|s| SliceWork {
        task,
        batch: b,
        slice: s as u32,
        obs,
        rows: 0,
        d,
        k,
        x: Vec::new(),
        resp: Vec::new(),
    }));
    out
}

/// The fixed-point statistics of one slice (nothing for an empty one).
pub fn summarize_slice(work: &SliceWork) -> Result<Vec<(StatKey, i128)>> {
    if work.rows == 0 {
        return Ok(Vec::new());
    }
    let shape = |len: usize, cols: usize, what: &str| {
        if len == work.rows * cols {
            Ok(())
        } else {
            Err(Error::Timely(format!(
                "slice {} of batch {}: {what} has {len} values, expected {} x {cols}",
                work.slice, work.batch, work.rows
            )))
        }
    };
    shape(work.x.len(), work.d, "x")?;
    shape(work.resp.len(), work.k, "resp")?;
    let x = ArrayView2::from_shape((work.rows, work.d), &work.x)
        .map_err(|e| Error::Timely(e.to_string()))?;
    let resp = ArrayView2::from_shape((work.rows, work.k), &work.resp)
        .map_err(|e| Error::Timely(e.to_string()))?;
    encode(&Summary::from_resp(work.obs, x, resp)?)
}

type StatUpdate = ((BatchId, StatKey), TaskRound, i128);

/// The summarize stage: slices in (from anywhere), statistics changes out (on the slices'
/// owners), with what each worker did and the slices that failed.
#[allow(clippy::type_complexity)]
pub fn summarize<'scope>(
    work: Stream<'scope, TaskRound, Vec<SliceWork>>,
    name: &str,
) -> (
    Stream<'scope, TaskRound, Vec<StatUpdate>>,
    Stream<'scope, TaskRound, Vec<Summarized>>,
    Stream<'scope, TaskRound, Vec<SliceFailure>>,
) {
    let scope = work.scope();
    let worker = timely::dataflow::Scope::index(&scope);
    let mut builder = OperatorBuilder::new(format!("Summarize: {name}"), scope);
    let mut input = builder.new_input(
        work,
        Exchange::new(|w: &SliceWork| w.batch.wrapping_add(u64::from(w.slice))),
    );
    let (stats_out, stats) = builder.new_output::<Vec<StatUpdate>>();
    let (done_out, done) = builder.new_output::<Vec<Summarized>>();
    let (fail_out, failures) = builder.new_output::<Vec<SliceFailure>>();
    let mut stats_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<StatUpdate>>>::from(stats_out);
    let mut done_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<Summarized>>>::from(done_out);
    let mut fail_out =
        OutputBuilder::<_, CapacityContainerBuilder<Vec<SliceFailure>>>::from(fail_out);
    // What the collection holds for each slice this worker owns, to retract on its next change.
    let mut published: HashMap<(BatchId, u32), Vec<(StatKey, i128)>> = HashMap::new();
    builder.build(move |_| {
        move |_| {
            let (mut stats_s, mut done_s, mut fail_s) = (
                stats_out.activate(),
                done_out.activate(),
                fail_out.activate(),
            );
            input.for_each_stamp(|cap, data| {
                let Some(time) = cap.least().copied() else {
                    return;
                };
                let mut changes = Vec::new();
                let mut did = Summarized {
                    worker,
                    slices: 0,
                    points: 0,
                };
                for batch in data {
                    for w in batch.drain(..) {
                        match summarize_slice(&w) {
                            Ok(now) => {
                                let key = (w.batch, w.slice);
                                for (k, v) in published.get(&key).into_iter().flatten() {
                                    changes.push(((w.batch, *k), time, -*v));
                                }
                                for (k, v) in &now {
                                    changes.push(((w.batch, *k), time, *v));
                                }
                                if now.is_empty() {
                                    published.remove(&key);
                                } else {
                                    published.insert(key, now);
                                }
                                did.slices += u64::from(w.rows > 0);
                                did.points += w.rows as u64;
                            }
                            Err(e) => {
                                let c = cap.delayed(&time, fail_s.output_index());
                                fail_s.session(&c).give(SliceFailure {
                                    task: w.task,
                                    message: e.to_string(),
                                });
                            }
                        }
                    }
                }
                let c = cap.delayed(&time, stats_s.output_index());
                stats_s.session(&c).give_iterator(changes.into_iter());
                let c = cap.delayed(&time, done_s.output_index());
                done_s.session(&c).give(did);
            });
        }
    });
    (stats, done, failures)
}
