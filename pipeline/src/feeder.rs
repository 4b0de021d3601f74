//! The graph's input side: each worker feeds its shard of every task, in stream order, as the
//! [`TaskFeed`] delivers complete tasks.
//!
//! Worker 0 alone asks the feed what comes next and broadcasts its decisions (where the stream
//! starts, each task, its end) to every worker of every process through a small control
//! dataflow, so that all of them feed the same tasks in the same order. A worker whose process
//! was told to stop (SIGINT, SIGTERM) asks worker 0 through the same dataflow, so stopping any
//! process of a cluster stops all of them at the last checkpoint.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use stellar_data::{Episode, Task, TaskRound, task_round};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::operators::vec::Broadcast;
use timely::dataflow::operators::{Input, Inspect};
use timely::dataflow::{InputHandle, ProbeHandle};

use crate::feed::{FeedPoll, TaskFeed};

/// What worker 0 decided about the stream, or a worker's request to stop it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Decision {
    /// The stream position of the first task (the tasks before it are in the checkpoint).
    Start(usize),
    /// The next task of the stream is complete.
    Task(Task),
    /// No task comes after the ones decided.
    End,
    /// The process of this worker (its index) was told to stop.
    StopRequested(usize),
}

/// The decisions one worker has received, in order.
#[derive(Debug, Default)]
struct Decided {
    first: Option<usize>,
    tasks: Vec<Task>,
    ended: bool,
    /// The first worker that asked to stop.
    stop_requested_by: Option<usize>,
}

impl Decided {
    fn apply(&mut self, d: Decision) {
        match d {
            Decision::Start(first) => self.first = Some(first),
            Decision::Task(task) => self.tasks.push(task),
            Decision::End => self.ended = true,
            Decision::StopRequested(worker) => {
                self.stop_requested_by.get_or_insert(worker);
            }
        }
    }
}

/// Feeds the graph task after task: worker 0 polls the feed for the next complete task and
/// broadcasts it; every worker then sends its shard of the task's episodes and closes the
/// task's round 0. At most one task is read ahead of the one training. While it waits (for the
/// feed or for the graph) a worker keeps stepping its dataflows, so the sharded statistics go
/// on.
#[allow(clippy::too_many_arguments)]
pub(crate) fn feed_tasks<F: TaskFeed + ?Sized>(
    worker: &mut timely::worker::Worker,
    feed: &F,
    stop: &AtomicBool,
    halt: &AtomicBool,
    first: usize,
    (index, peers): (usize, usize),
    mut episodes_in: InputHandle<TaskRound, CapacityContainerBuilder<Vec<Episode>>>,
    mut tasks_in: InputHandle<TaskRound, CapacityContainerBuilder<Vec<Task>>>,
    probe: &ProbeHandle<TaskRound>,
) {
    let decided = Rc::new(RefCell::new(Decided::default()));
    let mut control = InputHandle::<u64, CapacityContainerBuilder<Vec<Decision>>>::new();
    let sink = Rc::clone(&decided);
    worker.dataflow::<u64, _, _>(|scope| {
        scope
            .input_from(&mut control)
            .broadcast()
            .inspect(move |d| sink.borrow_mut().apply(d.clone()));
    });
    // Only worker 0 decides; the others keep their control inputs to ask for a stop, and
    // close them when the stream has ended.
    if index == 0 {
        control.send(Decision::Start(first));
        control.flush();
    }
    let mut control = Some(control);
    let mut asked_to_stop = false;
    // Tasks worker 0 has decided (it decides one more once it has fed them all).
    let mut sent = 0;
    let mut next: Option<usize> = None;
    let idle = Some(Duration::from_millis(50));
    // An open stream can wait long for its next task: say so once per task.
    let mut announced = None;
    loop {
        if index != 0 {
            if let Some(handle) = control
                .as_mut()
                .filter(|_| !asked_to_stop && stop.load(Ordering::SeqCst))
            {
                handle.send(Decision::StopRequested(index));
                handle.flush();
                asked_to_stop = true;
            }
        } else if let Some(handle) = control.as_mut() {
            let requested_by = decided.borrow().stop_requested_by;
            if let Some(by) = requested_by.filter(|_| !stop.load(Ordering::SeqCst)) {
                // Another process was told to stop: this one stops as if told itself, so the
                // report and the exit status say the run did not finish.
                eprintln!("worker {by} was told to stop: stopping the cluster");
                stop.store(true, Ordering::SeqCst);
            }
            if stop.load(Ordering::SeqCst) {
                halt.store(true, Ordering::SeqCst);
            }
            let fed = next.map_or(0, |n| n - first);
            let mut end = halt.load(Ordering::SeqCst);
            if !end && sent == fed {
                match feed.poll(first + sent) {
                    Ok(FeedPoll::Ready(task)) => {
                        handle.send(Decision::Task(task));
                        // An input holds records until flushed (or advanced, or closed).
                        handle.flush();
                        sent += 1;
                    }
                    Ok(FeedPoll::Ended) => end = true,
                    Ok(FeedPoll::Pending) => {
                        let position = first + sent;
                        if announced != Some(position) && !probe.less_than(&task_round(position, 0))
                        {
                            eprintln!(
                                "waiting for task {} of the stream (all earlier tasks learned)",
                                position + 1
                            );
                            announced = Some(position);
                        }
                    }
                    Err(e) => {
                        // The feed itself failed (an unreadable dataset): end the stream; the
                        // tasks learned so far stay checkpointed.
                        eprintln!("stopping: {e:#}");
                        end = true;
                    }
                }
            }
            if end {
                handle.send(Decision::End);
                control = None;
            }
        }
        let (start, task, ended) = {
            let d = decided.borrow();
            let start = d.first;
            let at = next.or(start).map(|n| n - start.unwrap_or(0));
            (start, at.and_then(|i| d.tasks.get(i).cloned()), d.ended)
        };
        let Some(start) = start else {
            // Worker 0's first decision has not arrived yet.
            worker.step_or_park(idle);
            continue;
        };
        let position = match next {
            Some(n) => n,
            None => {
                episodes_in.advance_to(task_round(start, 0));
                tasks_in.advance_to(task_round(start, 0));
                next = Some(start);
                start
            }
        };
        match task {
            // One task ahead at most: task `position - 2` must be done before `position` is
            // read.
            Some(_) if position > start && probe.less_than(&task_round(position - 1, 0)) => {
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
                next = Some(position + 1);
                episodes_in.advance_to(task_round(position + 1, 0));
                tasks_in.advance_to(task_round(position + 1, 0));
                worker.step();
            }
            None if ended => break,
            None => {
                worker.step_or_park(idle);
            }
        }
    }
    // Closing the inputs lets the frontier pass the last task; then drain the graph.
    drop(control);
    episodes_in.close();
    tasks_in.close();
    while worker.step_or_park(idle) {}
}
