//! Rollouts on several environments at once, in lockstep.
//!
//! Evaluation dominates a CPU run's time: every cell of R is tens of rollouts, each a few
//! hundred simulator steps and a diffusion sample per chunk. With `N` environments (simulator
//! processes) the rollouts of a task go `N` at a time: each round, the policy answers every
//! waiting environment in one batched call ([`ChunkPolicy::act_slots`]), then the environments
//! execute their chunks side by side, one thread each. Episode `i` starts in the first free
//! slot, slots in order, and the policy is reset with the episode's seed
//! ([`ChunkPolicy::reset_slot`]); a policy that draws each episode's noise from its seed acts
//! the same whatever runs beside it, so results do not depend on `N`, and with `N = 1` the
//! calls are exactly those of [`crate::success_rate`].

use std::thread;

use stellar_data::{Environment, EpisodeStart, Observation, ResetRequest, StepOutcome, Task};

use crate::{
    ChunkPolicy, EVAL_SEED_OFFSET, Error, Result, Rollout, RolloutSpec, checked_chunk,
    env_task_name,
};

/// An episode under way in a slot.
struct Running {
    episode: usize,
    steps: usize,
    observation: Observation,
}

/// `episodes` rollouts of `task`, seeded `EVAL_SEED_OFFSET + 0, 1, ...`, spread over `envs`
/// (rollout slot `k` is `envs[k]`); returned in episode order.
pub fn parallel_rollouts<E: Environment + Send>(
    envs: &mut [E],
    policy: &mut dyn ChunkPolicy,
    task: &Task,
    episodes: usize,
    spec: RolloutSpec,
) -> Result<Vec<Rollout>> {
    let Some(first) = envs.first() else {
        return Err(Error::Policy {
            task: task.instruction.clone(),
            message: "no environment to roll out in".into(),
        });
    };
    let name = env_task_name(first, task);
    let action_dim = first.spec().action_dim;
    let env_err = |source| Error::Environment {
        task: name.clone(),
        source,
    };
    let seed = |episode: usize| EVAL_SEED_OFFSET + episode as u64;
    let mut done: Vec<Option<Rollout>> = vec![None; episodes];
    let mut slots: Vec<Option<Running>> = (0..envs.len()).map(|_| None).collect();
    let mut next = 0;
    loop {
        // Free slots start the next episodes, their resets side by side.
        let starting: Vec<(usize, usize)> = slots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_none())
            .map(|(k, _)| k)
            .zip(next..episodes)
            .collect();
        next += starting.len();
        let requests: Vec<ResetRequest> = starting
            .iter()
            .map(|&(_, e)| ResetRequest::seeded(name.clone(), seed(e)))
            .collect();
        let starting_slots: Vec<usize> = starting.iter().map(|&(k, _)| k).collect();
        let starts = side_by_side(envs, &starting_slots, |env, i| env.reset(&requests[i]));
        for ((k, episode), start) in starting.into_iter().zip(starts) {
            let EpisodeStart { observation, .. } = start.map_err(env_err)?;
            policy.reset_slot(k, seed(episode));
            slots[k] = Some(Running {
                episode,
                steps: 0,
                observation,
            });
        }
        let waiting: Vec<usize> = (0..slots.len()).filter(|&k| slots[k].is_some()).collect();
        if waiting.is_empty() {
            break;
        }
        let observations: Vec<&Observation> = waiting
            .iter()
            .filter_map(|&k| slots[k].as_ref().map(|r| &r.observation))
            .collect();
        let chunks = policy
            .act_slots(task, &waiting, &observations)
            .map_err(|message| Error::Policy {
                task: name.clone(),
                message,
            })?;
        if chunks.len() != waiting.len() {
            return Err(Error::Policy {
                task: name.clone(),
                message: format!(
                    "answered {} of {} observations",
                    chunks.len(),
                    waiting.len()
                ),
            });
        }
        let mut checked = Vec::with_capacity(waiting.len());
        for (&k, chunk) in waiting.iter().zip(chunks) {
            let steps = slots[k].as_ref().map_or(0, |r| r.steps);
            checked.push(checked_chunk(chunk, action_dim, spec, steps, &name)?);
        }
        let outcomes = side_by_side(envs, &waiting, |env, i| env.step_chunk(&checked[i]));
        for (&k, outcome) in waiting.iter().zip(outcomes) {
            let outcome: StepOutcome = outcome.map_err(env_err)?;
            let Some(run) = slots[k].as_mut() else {
                continue;
            };
            run.steps += outcome.executed.max(1);
            let finished = outcome.success || outcome.done || run.steps >= spec.max_steps;
            if finished {
                done[run.episode] = Some(Rollout {
                    seed: seed(run.episode),
                    success: outcome.success,
                    steps: run.steps,
                });
                slots[k] = None;
            } else {
                run.observation = outcome.observation;
            }
        }
    }
    done.into_iter()
        .enumerate()
        .map(|(e, r)| {
            r.ok_or_else(|| Error::Policy {
                task: name.clone(),
                message: format!("episode {e} never finished"),
            })
        })
        .collect()
}

/// Runs `work(env, i)` for each slot `slots[i]` on that slot's environment, one thread per
/// slot when there are several; results in `slots` order (a panicking worker is an error).
fn side_by_side<E, R, W>(envs: &mut [E], slots: &[usize], work: W) -> Vec<stellar_data::Result<R>>
where
    E: Environment + Send,
    R: Send,
    W: Fn(&mut E, usize) -> stellar_data::Result<R> + Sync,
{
    let mut picked: Vec<(usize, &mut E)> = Vec::with_capacity(slots.len());
    for (k, env) in envs.iter_mut().enumerate() {
        if let Some(i) = slots.iter().position(|&slot| slot == k) {
            picked.push((i, env));
        }
    }
    if picked.len() <= 1 {
        return picked.into_iter().map(|(i, env)| work(env, i)).collect();
    }
    let work = &work;
    let mut results: Vec<(usize, stellar_data::Result<R>)> = thread::scope(|scope| {
        let handles: Vec<_> = picked
            .into_iter()
            .map(|(i, env)| (i, scope.spawn(move || work(env, i))))
            .collect();
        handles
            .into_iter()
            .map(|(i, h)| {
                let result = h.join().unwrap_or_else(|_| {
                    Err(stellar_data::Error::Environment(
                        "an evaluation worker thread panicked".into(),
                    ))
                });
                (i, result)
            })
            .collect()
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}
