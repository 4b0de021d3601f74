//! The `evaluate` stage: after each task, closed-loop rollouts of every task seen so far fill
//! one row of the success matrix.
//!
//! It owns the environment (a simulator started on first use) and borrows the policy: the
//! trainer lends it with each request ([`EvalRequest::policy`]) and takes no step until the
//! row has come back to it, so the policy is never used from two places at once.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use stellar_data::{Task, TaskRound};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

use crate::{ChunkPolicy, Error, Score, Scorer};

/// A request to evaluate a lent policy on `tasks`.
pub struct EvalRequest<P> {
    /// Position of the learned task in the stream (the row of R).
    pub stage: usize,
    /// The task just learned.
    pub learned: Task,
    /// Every task to evaluate, in stream order.
    pub tasks: Vec<Task>,
    /// The policy, lent by the trainer for the duration of the evaluation.
    pub policy: Rc<RefCell<P>>,
}

impl<P> Clone for EvalRequest<P> {
    fn clone(&self) -> Self {
        Self {
            stage: self.stage,
            learned: self.learned.clone(),
            tasks: self.tasks.clone(),
            policy: Rc::clone(&self.policy),
        }
    }
}

/// One row of the success matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRow {
    /// Position of the learned task in the stream.
    pub stage: usize,
    /// The task just learned.
    pub learned: Task,
    /// The score of each evaluated task, in order (success rate in `[0, 1]`, or offline
    /// action error).
    pub row: Vec<f64>,
    /// The per-episode values behind each score ([`crate::Score::samples`]).
    pub samples: Vec<Vec<f64>>,
    /// Wall time of the evaluation.
    pub took: Duration,
}

/// An evaluation that failed.
#[derive(Debug, Clone)]
pub struct EvalFailure {
    /// Position of the learned task in the stream.
    pub stage: usize,
    /// What went wrong.
    pub error: Arc<Error>,
}

/// Called after each task's rollouts with the task and its success rate.
pub type OnTask = Box<dyn FnMut(&Task, f64)>;

/// How the evaluate stage scores.
pub struct EvalStage {
    /// Scores one task (closed loop or offline); None: no evaluation, every row is empty.
    pub scorer: Option<Box<dyn Scorer>>,
    /// Called after each task's score with (task, its score) (progress display).
    pub on_task: OnTask,
}

/// The evaluate stage on a stream of requests.
pub trait Evaluate<'scope, P: ChunkPolicy + 'static> {
    /// A row of R per request; the second stream has evaluations that failed.
    fn evaluate(
        self,
        stage: EvalStage,
    ) -> (
        Stream<'scope, TaskRound, Vec<EvalRow>>,
        Stream<'scope, TaskRound, Vec<EvalFailure>>,
    );
}

impl<'scope, P: ChunkPolicy + 'static> Evaluate<'scope, P>
    for Stream<'scope, TaskRound, Vec<EvalRequest<P>>>
{
    fn evaluate(
        self,
        stage: EvalStage,
    ) -> (
        Stream<'scope, TaskRound, Vec<EvalRow>>,
        Stream<'scope, TaskRound, Vec<EvalFailure>>,
    ) {
        let EvalStage {
            mut scorer,
            mut on_task,
        } = stage;
        let mut builder = OperatorBuilder::new("Evaluate".to_owned(), self.scope());
        let mut input = builder.new_input(self, Pipeline);
        let (rows_out, rows) = builder.new_output::<Vec<EvalRow>>();
        let (fail_out, failures) = builder.new_output::<Vec<EvalFailure>>();
        let mut rows_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<EvalRow>>>::from(rows_out);
        let mut fail_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<EvalFailure>>>::from(fail_out);
        builder.build(move |_| {
            move |_| {
                let (mut rows_s, mut fail_s) = (rows_out.activate(), fail_out.activate());
                input.for_each_stamp(|cap, data| {
                    let Some(time) = cap.least().copied() else {
                        return;
                    };
                    for batch in data {
                        for request in batch.drain(..) {
                            let started = Instant::now();
                            let result = (|| -> Result<Vec<Score>, Error> {
                                let Some(scorer) = scorer.as_mut() else {
                                    return Ok(Vec::new());
                                };
                                let mut policy =
                                    request.policy.try_borrow_mut().map_err(|_| Error::Policy {
                                        task: request.learned.instruction.clone(),
                                        message: "the lent policy is in use elsewhere".into(),
                                    })?;
                                let mut row = Vec::with_capacity(request.tasks.len());
                                for task in &request.tasks {
                                    stellar_data::crash_point("evaluate-task");
                                    policy.prepare(task).map_err(|message| Error::Policy {
                                        task: task.instruction.clone(),
                                        message,
                                    })?;
                                    let score = scorer.score(&mut *policy, task);
                                    let finished = policy.finish();
                                    let score = score?;
                                    finished.map_err(|message| Error::Policy {
                                        task: task.instruction.clone(),
                                        message,
                                    })?;
                                    on_task(task, score.value);
                                    row.push(score);
                                }
                                Ok(row)
                            })();
                            match result {
                                Ok(row) => {
                                    let c = cap.delayed(&time, rows_s.output_index());
                                    rows_s.session(&c).give(EvalRow {
                                        stage: request.stage,
                                        learned: request.learned,
                                        row: row.iter().map(|s| s.value).collect(),
                                        samples: row.into_iter().map(|s| s.samples).collect(),
                                        took: started.elapsed(),
                                    });
                                }
                                Err(error) => {
                                    let c = cap.delayed(&time, fail_s.output_index());
                                    fail_s.session(&c).give(EvalFailure {
                                        stage: request.stage,
                                        error: Arc::new(error),
                                    });
                                }
                            }
                        }
                    }
                });
            }
        });
        (rows, failures)
    }
}
