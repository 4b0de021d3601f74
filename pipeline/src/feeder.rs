//! The graph's input side: each worker feeds its shard of every task, in stream order, as the
//! [`TaskFeed`] delivers complete tasks.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use stellar_data::{Episode, Task, TaskRound, task_round};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::{InputHandle, ProbeHandle};

use crate::feed::{FeedPoll, TaskFeed};

/// The tasks decided so far (by worker 0, from the feed) and whether the stream has ended.
#[derive(Debug, Default)]
pub(crate) struct Decided {
    tasks: Vec<Task>,
    ended: bool,
}

/// Feeds the graph task after task: worker 0 polls the feed for the next complete task and
/// records it; every worker then sends its shard of the task's episodes and closes the task's
/// round 0. At most one task is read ahead of the one training. While it waits (for the feed
/// or for the graph) a worker keeps stepping its dataflow, so the sharded statistics go on.
#[allow(clippy::too_many_arguments)]
pub(crate) fn feed_tasks<F: TaskFeed + ?Sized>(
    worker: &mut timely::worker::Worker,
    feed: &F,
    decided: &Mutex<Decided>,
    stop: &AtomicBool,
    halt: &AtomicBool,
    first: usize,
    (index, peers): (usize, usize),
    mut episodes_in: InputHandle<TaskRound, CapacityContainerBuilder<Vec<Episode>>>,
    mut tasks_in: InputHandle<TaskRound, CapacityContainerBuilder<Vec<Task>>>,
    probe: &ProbeHandle<TaskRound>,
) {
    let mut next = first;
    episodes_in.advance_to(task_round(next, 0));
    tasks_in.advance_to(task_round(next, 0));
    let idle = Some(Duration::from_millis(50));
    // An open stream can wait long for its next task: say so once per task.
    let mut announced = None;
    loop {
        if index == 0 {
            let mut d = decided.lock().unwrap_or_else(|p| p.into_inner());
            if stop.load(Ordering::SeqCst) {
                halt.store(true, Ordering::SeqCst);
            }
            if halt.load(Ordering::SeqCst) {
                d.ended = true;
            } else if !d.ended && d.tasks.len() == next - first {
                match feed.poll(next) {
                    Ok(FeedPoll::Ready(task)) => d.tasks.push(task),
                    Ok(FeedPoll::Ended) => d.ended = true,
                    Ok(FeedPoll::Pending) => {
                        if announced != Some(next) && !probe.less_than(&task_round(next, 0)) {
                            eprintln!(
                                "waiting for task {} of the stream (all earlier tasks learned)",
                                next + 1
                            );
                            announced = Some(next);
                        }
                    }
                    Err(e) => {
                        // The feed itself failed (an unreadable dataset): end the stream; the
                        // tasks learned so far stay checkpointed.
                        eprintln!("stopping: {e:#}");
                        d.ended = true;
                    }
                }
            }
        }
        let (task, ended) = {
            let d = decided.lock().unwrap_or_else(|p| p.into_inner());
            (d.tasks.get(next - first).cloned(), d.ended)
        };
        match task {
            // One task ahead at most: task `next - 2` must be done before `next` is read.
            Some(_) if next > first && probe.less_than(&task_round(next - 1, 0)) => {
                worker.step_or_park(idle);
            }
            Some(task) => {
                for episode in feed.episodes(&task, index, peers) {
                    match episode {
                        Ok(e) => episodes_in.send(e),
                        Err(e) => eprintln!("skipped an unreadable episode: {e}"),
                    }
                }
                if index == 0 {
                    tasks_in.send(task);
                }
                next += 1;
                episodes_in.advance_to(task_round(next, 0));
                tasks_in.advance_to(task_round(next, 0));
                worker.step();
            }
            None if ended => break,
            None => {
                worker.step_or_park(idle);
            }
        }
    }
    // Closing the inputs lets the frontier pass the last task; then drain the graph.
    episodes_in.close();
    tasks_in.close();
    while worker.step_or_park(idle) {}
}
