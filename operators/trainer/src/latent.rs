//! The `latent` stage: a knowledge round's items encoded by the current VAE.
//!
//! The model comes with the request, lent by `train` (which takes no step until the round's
//! snapshot is back), so the latents are those of the VAE after the round's update step; no
//! copy of the weights and no side channel. For TS-Stellar both levels are encoded (task,
//! then skill), each a posterior sample drawn from torch's generator in that order.

use std::sync::Arc;
use std::time::Instant;

use stellar_data::{TaskRound, position_of};
use stellar_memovb::RoundLatents;
use stellar_policy::TextEncoder;
use timely::container::CapacityContainerBuilder;
use timely::dataflow::Stream;
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::generic::OutputBuilder;
use timely::dataflow::operators::generic::builder_rc::OperatorBuilder;

use crate::error::Error;
use crate::train::{LatentRequest, TrainFailure};

/// The latent stage on a stream of requests.
pub trait EncodeLatents<'scope> {
    /// Each request's items encoded at the task level (and the skill level when `skills`);
    /// the second stream has requests that failed.
    fn encode_latents(
        self,
        skills: bool,
    ) -> (
        Stream<'scope, TaskRound, Vec<RoundLatents>>,
        Stream<'scope, TaskRound, Vec<TrainFailure>>,
    );
}

impl<'scope, E: TextEncoder + 'static> EncodeLatents<'scope>
    for Stream<'scope, TaskRound, Vec<LatentRequest<E>>>
{
    fn encode_latents(
        self,
        skills: bool,
    ) -> (
        Stream<'scope, TaskRound, Vec<RoundLatents>>,
        Stream<'scope, TaskRound, Vec<TrainFailure>>,
    ) {
        let mut builder = OperatorBuilder::new("Latent".to_owned(), self.scope());
        let mut input = builder.new_input(self, Pipeline);
        let (latents_out, latents) = builder.new_output::<Vec<RoundLatents>>();
        let (fail_out, failures) = builder.new_output::<Vec<TrainFailure>>();
        let mut latents_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<RoundLatents>>>::from(latents_out);
        let mut fail_out =
            OutputBuilder::<_, CapacityContainerBuilder<Vec<TrainFailure>>>::from(fail_out);
        builder.build(move |_| {
            move |_| {
                let (mut lat_s, mut fail_s) = (latents_out.activate(), fail_out.activate());
                input.for_each_stamp(|cap, data| {
                    let Some(time) = cap.least().copied() else {
                        return;
                    };
                    for batch in data {
                        for request in batch.drain(..) {
                            let started = Instant::now();
                            let encoded = (|| {
                                let (_, items) =
                                    request.plan.update(request.update).ok_or_else(|| {
                                        Error::Data(format!(
                                            "the plan has no update {}",
                                            request.update
                                        ))
                                    })?;
                                let mut model = request.model.try_borrow_mut().map_err(|_| {
                                    Error::Data("the lent model is in use elsewhere".into())
                                })?;
                                model.round_latents(&items, skills)
                            })();
                            match encoded {
                                Ok((z_task, z_skill)) => {
                                    let c = cap.delayed(&time, lat_s.output_index());
                                    lat_s.session(&c).give(RoundLatents {
                                        task: request.task,
                                        round: request.round,
                                        step: request.step,
                                        moves_seed: request.moves_seed,
                                        z_task: Arc::new(z_task),
                                        z_skill,
                                        encode_time: started.elapsed(),
                                    });
                                }
                                Err(error) => {
                                    let c = cap.delayed(&time, fail_s.output_index());
                                    fail_s.session(&c).give(TrainFailure {
                                        stage: position_of(time),
                                        task: (*request.plan.task).clone(),
                                        error: Arc::new(error),
                                    });
                                }
                            }
                        }
                    }
                });
            }
        });
        (latents, failures)
    }
}
