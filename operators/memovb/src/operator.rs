//! The "incremental memoVB global statistics" operator: a collection of per-batch statistics,
//! `((batch, key), fixed value)` updates, whose accumulation per key is the global summary.

use differential_dataflow::lattice::Lattice;
use differential_dataflow::{Hashable, VecCollection};
use timely::progress::Timestamp;

use crate::fixed::StatKey;

/// Identifier of a memoVB batch.
pub type BatchId = u64;

/// Global memoVB statistics from per-batch statistics.
pub trait MemoStats<'scope, T: Timestamp + Lattice + Ord> {
    /// The global summary: one `(key, sum over batches)` record per non-zero statistic. A batch
    /// revisited retracts its old statistics and inserts its new ones, and the output changes by
    /// exactly the difference (`SS = SS - SS_old[b] + SS_new[b]`), with no float drift.
    ///
    /// # Examples
    ///
    /// ```
    /// use std::sync::{Arc, Mutex};
    /// use differential_dataflow::input::Input;
    /// use stellar_memovb::{MemoStats, StatKey};
    ///
    /// let key = StatKey { comp: 0, slot: 0 };
    /// let seen = Arc::new(Mutex::new(Vec::new()));
    /// let sink = Arc::clone(&seen);
    /// timely::example(move |scope| {
    ///     let (mut input, stats) = scope.new_collection::<(u64, StatKey), i128>();
    ///     input.update((0, key), 7);   // batch 0 says N_0 = 7 (fixed point)
    ///     input.update((1, key), 5);   // batch 1 says N_0 = 5
    ///     input.update((0, key), -7);  // batch 0 revisited: old summary out...
    ///     input.update((0, key), 2);   // ...new summary in
    ///     stats.global_stats().inspect(move |((k, v), _t, diff)| {
    ///         sink.lock().unwrap().push((*k, *v, *diff));
    ///     });
    /// });
    /// assert_eq!(*seen.lock().unwrap(), vec![(key, 7, 1)]);
    /// ```
    fn global_stats(self) -> VecCollection<'scope, T, (StatKey, i128), isize>;
    /// [`MemoStats::global_stats`] with a name for the dataflow graph.
    fn global_stats_named(self, name: &str) -> VecCollection<'scope, T, (StatKey, i128), isize>;
}

impl<'scope, T> MemoStats<'scope, T> for VecCollection<'scope, T, (BatchId, StatKey), i128>
where
    T: Timestamp + Lattice + Ord,
    StatKey: Hashable,
{
    fn global_stats(self) -> VecCollection<'scope, T, (StatKey, i128), isize> {
        self.global_stats_named("MemoStats")
    }

    fn global_stats_named(self, name: &str) -> VecCollection<'scope, T, (StatKey, i128), isize> {
        use differential_dataflow::trace::implementations::{ValBuilder, ValSpine};
        // Dropping the batch id leaves the statistics' values in the differences; arranging by
        // key (exchanged by key hash) accumulates them, and the reduction reports each key's
        // accumulated value. Integer sums: sharding cannot change them.
        self.map(|(_batch, key)| key)
            .arrange_by_self_named(&format!("Arrange: {name}"))
            .reduce_abelian::<_, ValBuilder<StatKey, i128, T, isize>, ValSpine<StatKey, i128, T, isize>, _, _>(
                name,
                |_key, input, output| output.push((input[0].1, 1isize)),
                |vec, key, upds| {
                    vec.clear();
                    vec.extend(upds.drain(..).map(|(v, t, r)| ((*key, v), t, r)));
                },
            )
            .as_collection(|k, v| (*k, *v))
    }
}
