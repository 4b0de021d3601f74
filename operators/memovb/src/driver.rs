//! Runs the global-statistics dataflow on N timely workers for a sequence of rounds.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use differential_dataflow::input::Input;
use stellar_knowledge::{ObsKind, Summary};

use crate::error::{Error, Result};
use crate::fixed::{StatKey, decode, encode};
use crate::operator::{BatchId, MemoStats};

/// One change to the memoized per-batch statistics.
#[derive(Clone, Debug)]
pub enum Update {
    /// A batch's (new) summary enters.
    Insert(BatchId, Summary),
    /// A batch's old summary leaves (must be the summary that was inserted).
    Retract(BatchId, Summary),
}

type Encoded = Vec<Vec<(BatchId, Vec<(StatKey, i128)>)>>;
type Seen = Vec<(u64, StatKey, i128, isize)>;

/// Runs `rounds` of updates on `workers` timely workers (batch b's updates enter at worker
/// `b % workers`) and returns the global summary after every round, decoded to f64 (K is the
/// largest component seen in that round's statistics + 1). The integer sums are exact, so the
/// result is bit-identical for any number of workers.
pub fn run_rounds(
    workers: usize,
    kind: ObsKind,
    d: usize,
    rounds: &[Vec<Update>],
) -> Result<Vec<Summary>> {
    let fixed = run_rounds_fixed(workers, rounds)?;
    Ok(fixed.iter().map(|m| decode(kind, d, 0, m.iter())).collect())
}

/// Like [`run_rounds`], returning the exact fixed-point global statistics of every round.
pub fn run_rounds_fixed(
    workers: usize,
    rounds: &[Vec<Update>],
) -> Result<Vec<BTreeMap<StatKey, i128>>> {
    let mut enc: Encoded = Vec::with_capacity(rounds.len());
    for r in rounds {
        let mut v = Vec::with_capacity(r.len());
        for u in r {
            let (b, ss, sign) = match u {
                Update::Insert(b, ss) => (*b, ss, 1i128),
                Update::Retract(b, ss) => (*b, ss, -1i128),
            };
            v.push((
                b,
                encode(ss)?
                    .into_iter()
                    .map(|(k, x)| (k, sign * x))
                    .collect(),
            ));
        }
        enc.push(v);
    }
    let enc = Arc::new(enc);
    let seen: Arc<Mutex<Seen>> = Arc::new(Mutex::new(Vec::new()));
    let nrounds = rounds.len();
    let (enc2, seen2) = (Arc::clone(&enc), Arc::clone(&seen));
    let guards = timely::execute(timely::Config::process(workers.max(1)), move |worker| {
        let (index, peers) = (worker.index(), worker.peers());
        let sink = Arc::clone(&seen2);
        let (mut input, probe) = worker.dataflow::<u64, _, _>(|scope| {
            let (input, stats) = scope.new_collection::<(BatchId, StatKey), i128>();
            let (probe, _) = stats
                .global_stats()
                .inspect(move |((key, val), time, diff)| {
                    if let Ok(mut s) = sink.lock() {
                        s.push((*time, *key, *val, *diff));
                    }
                })
                .probe();
            (input, probe)
        });
        for (r, round) in enc2.iter().enumerate() {
            for (b, entries) in round {
                if (*b as usize) % peers == index {
                    for (key, v) in entries {
                        input.update((*b, *key), *v);
                    }
                }
            }
            input.advance_to(r as u64 + 1);
            input.flush();
            worker.step_while(|| probe.less_than(input.time()));
        }
    })
    .map_err(Error::Timely)?;
    for r in guards.join() {
        r.map_err(Error::Timely)?;
    }
    let seen = seen
        .lock()
        .map_err(|_| Error::Timely("a worker panicked".into()))?;
    let mut out = Vec::with_capacity(nrounds);
    for r in 0..nrounds as u64 {
        // The collection at round r: every output update at a time <= r, accumulated.
        let mut acc: BTreeMap<(StatKey, i128), isize> = BTreeMap::new();
        for (t, k, v, dif) in seen.iter() {
            if *t <= r {
                *acc.entry((*k, *v)).or_insert(0) += dif;
            }
        }
        let mut m = BTreeMap::new();
        for ((k, v), c) in acc {
            if c != 0 {
                m.insert(k, v);
            }
        }
        out.push(m);
    }
    Ok(out)
}
