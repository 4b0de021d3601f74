//! An evaluation episode's actions depend on the policy and the episode's seed only: the same
//! chunks whether the episode runs alone or batched beside others, in any slot, and after any
//! other episodes; another seed gives other chunks. What makes `eval.workers` not change R,
//! and `stellar deploy` replay a run's evaluation.
//! Needs the project venv for MiniLM (scripts/bootstrap.sh).
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

use stellar_data::{Observation, Task};
use stellar_eval::ChunkPolicy;
use stellar_policy::{DataSpec, MiniLm, PolicyConfig, Variant};
use stellar_trainer::PolicyModel;

fn task() -> Task {
    Task {
        index: 0,
        instruction: "Push the red block to the left.".into(),
        name: None,
    }
}

fn obs(t: usize) -> Observation {
    Observation {
        state: (0..6).map(|i| (t as f32 * 0.3 + i as f32).sin()).collect(),
        images: BTreeMap::new(),
    }
}

#[test]
fn an_episodes_actions_depend_on_its_seed_not_on_its_neighbours() {
    tch::manual_seed(0);
    let text = MiniLm::from_dir(
        &stellar_policy::text::minilm_model_dir().unwrap(),
        tch::Device::Cpu,
    )
    .unwrap();
    let spec = DataSpec {
        action_dim: 4,
        proprio_dim: 6,
        cameras: Vec::new(),
    };
    let mut model =
        PolicyModel::new(PolicyConfig::cpu_small(spec, Variant::TStellar), text).unwrap();
    let t = task();
    model.prepare(&t).unwrap();
    // Alone, slot 0, seed 7: three chunks.
    model.reset(7);
    let alone: Vec<_> = (0..3)
        .map(|s| ChunkPolicy::act(&mut model, &t, &obs(s)).unwrap())
        .collect();
    // Batched in slot 2 beside seeds 1 and 2, after other episodes drew noise.
    model.reset_slot(0, 1);
    model.reset_slot(1, 2);
    let _ = model.act_slots(&t, &[0, 1], &[&obs(9), &obs(9)]).unwrap();
    model.reset_slot(2, 7);
    let mut batched = Vec::new();
    for s in 0..3 {
        let (o0, o1, o2) = (obs(5), obs(6), obs(s));
        let chunks = model.act_slots(&t, &[0, 1, 2], &[&o0, &o1, &o2]).unwrap();
        assert_eq!(chunks.len(), 3);
        batched.push(chunks[2].clone());
    }
    for (a, b) in alone.iter().zip(&batched) {
        for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
            assert!((x - y).abs() < 1e-5, "seed 7 alone {x} vs batched {y}");
        }
    }
    // Another seed, other noise, other chunks.
    model.reset(8);
    let other = ChunkPolicy::act(&mut model, &t, &obs(0)).unwrap();
    let diff: f32 = other
        .iter()
        .flatten()
        .zip(alone[0].iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .sum();
    assert!(diff > 1e-3, "seeds 7 and 8 gave the same chunk");
    model.finish().unwrap();
}
