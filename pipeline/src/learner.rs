//! What the trainer operator drives: a continual learner.

use stellar_data::Task;
use stellar_replay::ChunkSample;

/// A continual learner as the dataflow's trainer operator sees it: it learns one task at a
/// time from that task's samples (Algorithm 2's inner loop, with its own replay buffer and
/// knowledge space), then is evaluated on every task seen so far.
///
/// It lives on worker 0 only (it owns the tch model and optimiser), so it need not be `Send`.
pub trait Learner {
    /// Learns task `task` from all its samples (the stream's epoch for that task is complete).
    fn learn_task(&mut self, task: &Task, samples: Vec<ChunkSample>) -> anyhow::Result<()>;
    /// Success rate in `[0, 1]` on each of `tasks` (closed loop), in order.
    fn evaluate(&mut self, tasks: &[Task]) -> anyhow::Result<Vec<f64>>;
}
