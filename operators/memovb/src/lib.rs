//! The memoVB global statistics of Stellar's knowledge space as a differential-dataflow
//! collection (the "incremental memoVB global statistics" operator of the design card).
//!
//! Per-batch summaries ([`stellar_knowledge::Summary`]) enter as `((batch, key), value)` updates
//! with the value in fixed point ([`fixed`]): a batch revisited retracts its old statistics and
//! inserts the new ones; [`MemoStats::global_stats`] maintains their sum, exactly, sharded
//! across timely workers by statistic, with the same result on any number of workers.
//! [`driver::run_rounds`] runs the whole thing for a sequence of rounds and returns the global
//! summary after each. [`FitKnowledge`] is the continual pipeline's `knowledge` stage: memoVB
//! updates whose published snapshot comes from this collection's sum.

#![forbid(missing_docs)]

pub mod driver;
pub mod error;
pub mod fixed;
pub mod knowledge;
pub mod operator;
pub mod publish;
pub mod summarize;

pub use driver::{Update, run_rounds, run_rounds_fixed};
pub use error::{Error, Result};
pub use fixed::{StatKey, decode, encode};
pub use knowledge::{
    FitKnowledge, KnowledgeFailure, KnowledgeStreams, KnowledgeUpdate, RoundLatents,
};
pub use operator::{BatchId, MemoStats};
pub use publish::{exact_snapshot, exact_total, snapshot_from_total};
pub use summarize::{SLICE_ROWS, SliceWork, Summarized, slices_of, summarize_slice};

/// Dependency crates, re-exported.
pub mod external {
    pub use differential_dataflow;
    pub use timely;
}
