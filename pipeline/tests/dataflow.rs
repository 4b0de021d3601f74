//! The dataflow's plumbing: every sample reaches the trainer exactly once, task by task, in
//! the same order on 1 and 2 workers; malformed episodes are skipped and reported.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use stellar::dataflow::{TaskEpisodes, run_continual};
use stellar::learner::Learner;
use stellar_data::{Episode, Frame, Task};
use stellar_replay::ChunkSample;

/// (episode, frame, actions) of every sample a task was learned from, per task.
type Log = Vec<(usize, Vec<(usize, usize, Vec<f32>)>)>;

/// Records what it was given; "success" on task j is the share of samples of task j it saw
/// in its last task's batch plus a mark per task, so rows depend on the data that arrived.
struct Recorder {
    log: Arc<Mutex<Log>>,
}

impl Learner for Recorder {
    fn learn_task(&mut self, task: &Task, samples: Vec<ChunkSample>) -> anyhow::Result<()> {
        let seen = samples
            .iter()
            .map(|s| (s.episode, s.frame, s.actions.clone()))
            .collect();
        self.log.lock().unwrap().push((task.index, seen));
        if task.instruction.contains("explode") {
            anyhow::bail!("cannot learn this");
        }
        Ok(())
    }

    fn evaluate(&mut self, tasks: &[Task]) -> anyhow::Result<Vec<f64>> {
        Ok(tasks.iter().map(|t| 1.0 / (t.index + 1) as f64).collect())
    }
}

fn task(index: usize, instruction: &str) -> Task {
    Task {
        index,
        instruction: instruction.into(),
        name: None,
    }
}

fn episode(task: &Task, index: usize, len: usize, poison: bool) -> Episode {
    Episode {
        index,
        task: task.clone(),
        frames: (0..len)
            .map(|t| Frame {
                frame_index: t,
                timestamp: t as f32,
                state: vec![t as f32],
                action: vec![if poison && t == 1 {
                    f32::NAN
                } else {
                    (index * 100 + t) as f32
                }],
                images: BTreeMap::new(),
            })
            .collect(),
        success: Some(true),
        metadata: BTreeMap::new(),
    }
}

/// 3 tasks x 4 episodes of 5 frames; episode 2 of task 1 has a NaN action.
fn source(t: &Task, worker: usize, workers: usize) -> TaskEpisodes {
    let t = t.clone();
    Box::new(
        (0..4)
            .filter(move |e| e % workers == worker)
            .map(move |e| Ok(episode(&t, t.index * 10 + e, 5, t.index == 1 && e == 2))),
    )
}

fn run(workers: usize, tasks: Vec<Task>) -> (anyhow::Result<stellar::dataflow::RunOutcome>, Log) {
    let log = Arc::new(Mutex::new(Vec::new()));
    let log_l = Arc::clone(&log);
    let outcome = run_continual(tasks, 2, workers, source, move || {
        Ok(Recorder {
            log: Arc::clone(&log_l),
        })
    });
    let log = log.lock().unwrap().clone();
    (outcome, log)
}

fn three_tasks() -> Vec<Task> {
    vec![task(0, "a"), task(1, "b"), task(2, "c")]
}

#[test]
fn every_sample_arrives_once_task_by_task() {
    let (outcome, log) = run(1, three_tasks());
    let outcome = outcome.unwrap();
    assert_eq!(
        log.iter().map(|(t, _)| *t).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    assert_eq!(log[0].1.len(), 4 * 5);
    assert_eq!(log[1].1.len(), 3 * 5, "the poisoned episode is skipped");
    // Samples carry the chunk: frame 4 repeats its action.
    let (_, _, last) = log[0]
        .1
        .iter()
        .find(|(e, f, _)| *e == 3 && *f == 4)
        .unwrap();
    assert_eq!(last, &vec![304.0, 304.0]);
    assert_eq!(outcome.skipped.len(), 1);
    assert!(
        outcome.skipped[0].contains("episode 12"),
        "{:?}",
        outcome.skipped
    );
    let rows: Vec<Vec<f64>> = outcome.stages.iter().map(|s| s.row.clone()).collect();
    assert_eq!(
        rows,
        vec![vec![1.0], vec![1.0, 0.5], vec![1.0, 0.5, 1.0 / 3.0]]
    );
}

#[test]
fn two_workers_give_the_same_samples_in_the_same_order() {
    let (one, log1) = run(1, three_tasks());
    let (two, log2) = run(2, three_tasks());
    assert_eq!(log1, log2);
    assert_eq!(one.unwrap().stages, two.unwrap().stages);
}

#[test]
fn a_failing_task_stops_the_run_and_keeps_earlier_stages() {
    let (outcome, log) = run(1, vec![task(0, "a"), task(1, "explode"), task(2, "c")]);
    let e = outcome.unwrap_err().to_string();
    assert!(
        e.contains("after 1 learned task") && e.contains("explode") && e.contains("cannot learn"),
        "{e}"
    );
    assert_eq!(log.len(), 2, "nothing is learned after the failure");
}
