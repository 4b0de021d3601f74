//! Lockstep rollouts on several real Meta-World server processes: the same outcomes as one
//! environment episode by episode for a policy without per-episode state, batched answers,
//! and the receding-horizon cut of each chunk.

use std::cell::RefCell;

use anyhow::{Result, bail};
use stellar_data::{Environment, Observation, Task};
use stellar_eval::{ChunkPolicy, RolloutSpec, parallel_rollouts, success_rate};
use stellar_sim::{SimClient, SimConfig};

fn metaworld() -> Result<SimConfig> {
    let Some(v) = std::env::var_os("STELLAR_VENV") else {
        bail!("STELLAR_VENV is not set: run scripts/bootstrap.sh, then `source scripts/env.sh`");
    };
    let mut cfg = SimConfig::metaworld().state_only();
    cfg.python = std::path::PathBuf::from(v).join("bin/python");
    Ok(cfg)
}

/// Reach: move the hand (state 0..3) towards the goal (state 36..39), a proportional
/// controller saturating at 1; `gain` weak enough that some episodes time out.
struct Reach {
    gain: f32,
    chunk: usize,
    batches: RefCell<Vec<usize>>,
}

impl ChunkPolicy for Reach {
    fn act(&mut self, _task: &Task, o: &Observation) -> Result<Vec<Vec<f32>>, String> {
        let s = &o.state;
        let mut a: Vec<f32> = (0..3)
            .map(|i| (self.gain * (s[36 + i] - s[i])).clamp(-1.0, 1.0))
            .collect();
        a.push(0.0);
        Ok(vec![a; self.chunk])
    }

    fn act_slots(
        &mut self,
        task: &Task,
        slots: &[usize],
        observations: &[&Observation],
    ) -> Result<Vec<Vec<Vec<f32>>>, String> {
        self.batches.borrow_mut().push(slots.len());
        observations.iter().map(|o| self.act(task, o)).collect()
    }
}

fn reach() -> Task {
    Task {
        index: 0,
        name: Some("reach-v3".into()),
        instruction: "Reach a goal position.".into(),
    }
}

#[test]
fn lockstep_rollouts_equal_one_environment_episode_by_episode() -> Result<()> {
    let cfg = metaworld()?;
    let task = reach();
    let spec = RolloutSpec {
        max_steps: 60,
        execute: 0,
    };
    let mut policy = Reach {
        gain: 3.0,
        chunk: 10,
        batches: RefCell::new(Vec::new()),
    };
    let mut one = SimClient::spawn(&cfg)?;
    let (_, sequential) = success_rate(&mut one, &mut policy, &task, 7, spec)?;
    let mut envs = vec![one, SimClient::spawn(&cfg)?, SimClient::spawn(&cfg)?];
    policy.batches.borrow_mut().clear();
    let parallel = parallel_rollouts(&mut envs, &mut policy, &task, 7, spec)?;
    assert_eq!(
        parallel, sequential,
        "same seeds, same outcomes, in episode order"
    );
    assert!(
        sequential.iter().any(|r| r.success) && sequential.iter().any(|r| !r.success),
        "the test needs both outcomes: {sequential:?}"
    );
    let batches = policy.batches.borrow().clone();
    assert_eq!(
        batches.iter().max(),
        Some(&3),
        "three slots answered at once: {batches:?}"
    );
    // One environment through the lockstep path is the sequential path.
    let single = parallel_rollouts(&mut envs[..1], &mut policy, &task, 7, spec)?;
    assert_eq!(single, sequential);
    for env in &mut envs {
        env.close()?;
    }
    Ok(())
}

#[test]
fn receding_horizon_executes_only_the_head_of_each_chunk() -> Result<()> {
    let cfg = metaworld()?;
    let task = reach();
    let mut env = SimClient::spawn(&cfg)?;
    let mut policy = Reach {
        gain: 0.0,
        chunk: 10,
        batches: RefCell::new(Vec::new()),
    };
    // A policy that never reaches: every rollout runs to the limit, replanning every 3 steps.
    let spec = RolloutSpec {
        max_steps: 20,
        execute: 3,
    };
    let out = parallel_rollouts(std::slice::from_mut(&mut env), &mut policy, &task, 1, spec)?;
    assert_eq!(out[0].steps, 20);
    assert!(!out[0].success);
    // ceil(20 / 3) = 7 chunks asked for.
    assert_eq!(policy.batches.borrow().len(), 7);
    env.close()?;
    Ok(())
}
