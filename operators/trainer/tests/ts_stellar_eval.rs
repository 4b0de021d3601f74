//! TS-Stellar at evaluation picks no skill group by task index: every step's skill prior is the
//! HDP mixture inferred from the episode's skill latents so far (the policy's own posterior
//! means of the observations it has seen), whatever the task's index says.
//! Needs the project venv for MiniLM (scripts/bootstrap.sh).
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::Arc;

use ndarray::{Array2, concatenate};
use stellar_data::{Image, Observation, Task};
use stellar_eval::ChunkPolicy;
use stellar_knowledge::{KnowledgeConfig, MemoVb, ModelKind, SkillKnowledge};
use stellar_policy::{CameraConfig, CameraKind, DataSpec, MiniLm, PolicyConfig, Variant};
use stellar_replay::ChunkSample;
use stellar_trainer::PolicyModel;

fn spec() -> DataSpec {
    DataSpec {
        action_dim: 4,
        proprio_dim: 6,
        cameras: vec![CameraConfig {
            name: "front".into(),
            kind: CameraKind::Static,
            height: 24,
            width: 24,
        }],
    }
}

fn task(index: usize) -> Task {
    let instruction = [
        "Push the red block to the left.",
        "Lift the blue cup off the table.",
    ][index];
    Task {
        index,
        instruction: instruction.into(),
        name: None,
    }
}

/// Observation `t` of task `k`: a task-coloured image with a moving square, a smooth state.
fn obs(k: usize, t: usize) -> Observation {
    let (h, w) = (24, 24);
    let mut data = vec![0u8; h * w * 3];
    for y in 0..h {
        for x in 0..w {
            let px = &mut data[(y * w + x) * 3..(y * w + x) * 3 + 3];
            px[k * 2] = 200;
            if x.abs_diff((2 * t) % w) < 3 && y.abs_diff((t + 7 * k) % h) < 3 {
                px.fill(255);
            }
        }
    }
    let sign = if k == 0 { 1.0 } else { -1.0 };
    Observation {
        state: (0..6)
            .map(|i| sign * (t as f32 * 0.3 + i as f32).sin() * 0.5)
            .collect(),
        images: BTreeMap::from([("front".to_string(), Image::new(h, w, 3, data).unwrap())]),
    }
}

fn sample(k: usize, t: usize) -> ChunkSample {
    let o = obs(k, t);
    ChunkSample {
        task: Arc::new(task(k)),
        episode: 0,
        frame: 0,
        state: o.state,
        images: o.images,
        actions: Vec::new(),
        action_dim: 1,
        valid: 0,
    }
}

#[test]
fn the_skill_prior_is_inferred_from_the_episode_not_the_task_index() {
    tch::manual_seed(0);
    let text = MiniLm::from_dir(
        &stellar_policy::text::minilm_model_dir().unwrap(),
        tch::Device::Cpu,
    )
    .unwrap();
    let mut model =
        PolicyModel::new(PolicyConfig::cpu_small(spec(), Variant::TsStellar), text).unwrap();
    // The knowledge of two tasks from the policy's own latents of 20 observations each.
    let mut skills = SkillKnowledge::new(KnowledgeConfig {
        birth_threshold: Some(5),
        ..KnowledgeConfig::default()
    })
    .unwrap();
    let mut z_task = Vec::new();
    for k in 0..2 {
        let s: Vec<ChunkSample> = (0..20).map(|t| sample(k, t)).collect();
        let refs: Vec<&ChunkSample> = s.iter().collect();
        z_task.push(model.encode_latents(&refs, 0, false).unwrap());
        let z = model.encode_latents(&refs, 1, false).unwrap();
        skills.update(k, z).unwrap();
    }
    let views: Vec<_> = z_task.iter().map(|z| z.view()).collect();
    let all = concatenate(ndarray::Axis(0), &views).unwrap();
    let task_space = MemoVb::fit(
        KnowledgeConfig {
            model: ModelKind::Dpmm,
            ..KnowledgeConfig::default()
        },
        all.view(),
    )
    .unwrap();
    let skills = Arc::new(skills);
    model
        .install_knowledge(
            &task_space.snapshot().unwrap(),
            Some(Arc::clone(&skills)),
            1,
        )
        .unwrap();

    // Evaluate task 0's observations under a task whose index says 1 and under its own: the
    // inferred priors are the same, and each is the HDP's inference from the latents so far.
    let mut priors = Vec::new();
    for index in [1, 0] {
        let mut t = task(0);
        t.index = index;
        model.prepare(&t).unwrap();
        model.reset(0);
        let mut seen: Vec<Array2<f64>> = Vec::new();
        let mut run = Vec::new();
        for step in 0..3 {
            let o = obs(0, 2 * step);
            ChunkPolicy::act(&mut model, &t, &o).unwrap();
            let s = sample(0, 2 * step);
            seen.push(model.encode_latents(&[&s], 1, false).unwrap());
            let v: Vec<_> = seen.iter().map(|z| z.view()).collect();
            let window = concatenate(ndarray::Axis(0), &v).unwrap();
            let want = skills.inferred_snapshot(window.view()).unwrap().unwrap();
            let got = model.eval_skill_prior().unwrap().clone();
            assert_eq!(got, want, "index {index} step {step}");
            run.push(got);
        }
        model.finish().unwrap();
        priors.push(run);
    }
    assert_eq!(priors[0], priors[1], "the task index changes nothing");
    // What a lookup by index would have installed (group 1's or group 0's fitted weights,
    // from 20 latents each) is not what three steps of the episode infer.
    for g in [0, 1] {
        let by_index = skills.snapshot_for(g).unwrap().unwrap();
        assert_ne!(priors[0][2].weights, by_index.weights, "group {g}");
    }
    // After the rollouts training resumes under the trained task's (1) own group.
    assert_eq!(
        model.training_skill_prior().unwrap(),
        skills.snapshot_for(1).unwrap()
    );
}
