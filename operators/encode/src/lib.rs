//! Stellar's `encode` stage: every worker cuts the episodes it reads into action-chunk samples
//! (the observation at each frame with the next `chunk` actions), validating each episode;
//! a malformed episode is reported on a second stream and skipped, the rest go on.
//!
//! The frozen text embedding of an instruction is computed once and cached by the policy's
//! `CachedTextEncoder` where observations are assembled (training batches, latents,
//! rollouts), so the samples carry the instruction, not its embedding: replay buffers and
//! checkpoints stay independent of the text encoder, and a sample crosses workers as it is.
#![forbid(missing_docs)]

use stellar_data::{Episode, TaskRound};
use stellar_replay::{ChunkSample, chunk_samples};
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

/// An episode the encoder skipped, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    /// Dataset index of the episode.
    pub episode: usize,
    /// Dataset index of its task.
    pub task: usize,
    /// What is wrong with it.
    pub reason: String,
}

/// The encode stage on a stream of episodes.
pub trait Encode<'scope> {
    /// Samples of every episode, each with the `chunk` actions that follow its frame; the
    /// second stream has the episodes that were skipped.
    ///
    /// # Examples
    ///
    /// ```
    /// use std::collections::BTreeMap;
    /// use std::sync::{Arc, Mutex};
    /// use stellar_data::{Episode, Frame, Task};
    /// use stellar_encode::Encode;
    /// use timely::dataflow::operators::{Inspect, ToStream};
    ///
    /// let task = Task { index: 3, instruction: "reach".into(), name: None };
    /// let frame = |i: usize, a: f32| Frame {
    ///     frame_index: i, timestamp: i as f32, state: vec![0.0], action: vec![a],
    ///     images: BTreeMap::new(),
    /// };
    /// let good = Episode {
    ///     index: 0, task: task.clone(), frames: (0..5).map(|i| frame(i, 1.0)).collect(),
    ///     success: None, metadata: BTreeMap::new(),
    /// };
    /// let mut bad = good.clone();
    /// bad.index = 1;
    /// bad.frames[2].action[0] = f32::NAN;
    /// let (samples, skipped) = (Arc::new(Mutex::new(0)), Arc::new(Mutex::new(Vec::new())));
    /// let (s, k) = (Arc::clone(&samples), Arc::clone(&skipped));
    /// timely::example(move |scope| {
    ///     let (ok, rejected) = vec![good, bad].to_stream(scope).container::<Vec<_>>().encode(2);
    ///     ok.inspect(move |_| *s.lock().unwrap() += 1);
    ///     rejected.inspect(move |r| k.lock().unwrap().push(r.episode));
    /// });
    /// assert_eq!(*samples.lock().unwrap(), 5); // one sample per frame of the good episode
    /// assert_eq!(*skipped.lock().unwrap(), vec![1]);
    /// ```
    fn encode(
        self,
        chunk: usize,
    ) -> (
        Stream<'scope, TaskRound, Vec<ChunkSample>>,
        Stream<'scope, TaskRound, Vec<Rejected>>,
    );

    /// [`Encode::encode`] with a name for the dataflow graph.
    fn encode_named(
        self,
        name: &str,
        chunk: usize,
    ) -> (
        Stream<'scope, TaskRound, Vec<ChunkSample>>,
        Stream<'scope, TaskRound, Vec<Rejected>>,
    );
}

impl<'scope> Encode<'scope> for Stream<'scope, TaskRound, Vec<Episode>> {
    fn encode(
        self,
        chunk: usize,
    ) -> (
        Stream<'scope, TaskRound, Vec<ChunkSample>>,
        Stream<'scope, TaskRound, Vec<Rejected>>,
    ) {
        self.encode_named("Encode", chunk)
    }

    fn encode_named(
        self,
        name: &str,
        chunk: usize,
    ) -> (
        Stream<'scope, TaskRound, Vec<ChunkSample>>,
        Stream<'scope, TaskRound, Vec<Rejected>>,
    ) {
        let mut builder = OperatorBuilder::new(name.to_owned(), self.scope());
        let mut input = builder.new_input(self, Pipeline);
        let (samples_out, samples) = builder.new_output::<Vec<ChunkSample>>();
        let (rejected_out, rejected) = builder.new_output::<Vec<Rejected>>();
        let mut samples_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<ChunkSample>>>::from(samples_out);
        let mut rejected_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<Rejected>>>::from(rejected_out);
        builder.build(move |_| {
            move |_| {
                let (mut ok_s, mut bad_s) = (samples_out.activate(), rejected_out.activate());
                input.for_each_stamp(|cap, data| {
                    let Some(time) = cap.least().copied() else {
                        return;
                    };
                    let ok_cap = cap.delayed(&time, ok_s.output_index());
                    let bad_cap = cap.delayed(&time, bad_s.output_index());
                    let mut ok = ok_s.session(&ok_cap);
                    let mut bad = bad_s.session(&bad_cap);
                    for batch in data {
                        for episode in batch.drain(..) {
                            match chunk_samples(&episode, chunk) {
                                Ok(samples) => ok.give_iterator(samples.into_iter()),
                                Err(e) => bad.give(Rejected {
                                    episode: episode.index,
                                    task: episode.task.index,
                                    reason: e.to_string(),
                                }),
                            }
                        }
                    }
                });
            }
        });
        (samples, rejected)
    }
}
