//! Samples, the replay buffer's stratified selection, batch mixing and the knowledge buffer.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};

use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_data::{Episode, Frame, Task};
use stellar_replay::{BatchMixer, KnowledgeBuffer, ReplayBuffer, chunk_samples};

fn episode(task: usize, index: usize, len: usize) -> Episode {
    Episode {
        index,
        task: Task {
            index: task,
            instruction: format!("task {task}"),
            name: None,
        },
        frames: (0..len)
            .map(|t| Frame {
                frame_index: t,
                timestamp: t as f32 * 0.1,
                state: vec![t as f32, index as f32],
                action: vec![t as f32, -(t as f32)],
                images: BTreeMap::new(),
            })
            .collect(),
        success: Some(true),
        metadata: BTreeMap::new(),
    }
}

#[test]
fn chunks_follow_the_episode_and_pad_with_the_last_action() {
    let samples = chunk_samples(&episode(0, 3, 5), 3).unwrap();
    assert_eq!(samples.len(), 5);
    assert_eq!(samples[0].actions, vec![0.0, -0.0, 1.0, -1.0, 2.0, -2.0]);
    assert_eq!(samples[0].valid, 3);
    // Frame 3: actions 3, 4, then 4 repeated.
    assert_eq!(samples[3].actions, vec![3.0, -3.0, 4.0, -4.0, 4.0, -4.0]);
    assert_eq!(samples[3].valid, 2);
    assert_eq!(samples[4].valid, 1);
    assert_eq!(samples[4].chunk(), 3);
    assert_eq!(samples[2].state, vec![2.0, 3.0]);
}

#[test]
fn bad_episodes_are_errors_naming_the_frame_and_field() {
    let mut e = episode(1, 4, 4);
    e.frames[2].action[1] = f32::NAN;
    let err = chunk_samples(&e, 2).unwrap_err().to_string();
    assert!(
        err.contains("episode 4") && err.contains("frame 2") && err.contains("`action`"),
        "{err}"
    );
    let mut e = episode(1, 4, 4);
    e.frames[3].action.push(0.0);
    assert!(
        chunk_samples(&e, 2)
            .unwrap_err()
            .to_string()
            .contains("frame 3")
    );
    assert!(chunk_samples(&episode(0, 0, 0), 2).is_err());
    assert!(chunk_samples(&episode(0, 0, 3), 0).is_err());
}

#[test]
fn quota_is_the_fraction_rounded_up_with_at_least_one() {
    let one_percent = ReplayBuffer::new(0.01).unwrap();
    assert_eq!(one_percent.quota(250), 3);
    assert_eq!(one_percent.quota(10), 1);
    assert_eq!(one_percent.quota(0), 0);
    assert_eq!(ReplayBuffer::new(0.0).unwrap().quota(1000), 0);
    assert_eq!(ReplayBuffer::new(1.0).unwrap().quota(7), 7);
    assert!(ReplayBuffer::new(1.5).is_err());
}

#[test]
fn replay_selection_is_stratified_over_episodes_and_time() {
    // 10 episodes x 100 frames, keep 10%: each stratum of 10 consecutive samples gives one,
    // so every episode keeps exactly 10 samples, one from each tenth of its motion.
    let samples: Vec<_> = (0..10)
        .flat_map(|e| chunk_samples(&episode(2, e, 100), 4).unwrap())
        .collect();
    let mut buffer = ReplayBuffer::new(0.1).unwrap();
    buffer.add_task(2, &samples, &mut StdRng::seed_from_u64(7));
    assert_eq!(buffer.len(), 100);
    for e in 0..10 {
        let frames: Vec<usize> = buffer
            .task(2)
            .iter()
            .filter(|s| s.episode == e)
            .map(|s| s.frame)
            .collect();
        assert_eq!(frames.len(), 10, "episode {e}");
        let deciles: BTreeSet<usize> = frames.iter().map(|f| f / 10).collect();
        assert_eq!(deciles.len(), 10, "episode {e}: {frames:?}");
    }
    // Seeded: the same seed keeps the same samples, another seed others.
    let mut again = ReplayBuffer::new(0.1).unwrap();
    again.add_task(2, &samples, &mut StdRng::seed_from_u64(7));
    assert_eq!(again.task(2), buffer.task(2));
    let mut other = ReplayBuffer::new(0.1).unwrap();
    other.add_task(2, &samples, &mut StdRng::seed_from_u64(8));
    assert_ne!(other.task(2), buffer.task(2));
}

#[test]
fn tasks_accumulate_and_batches_draw_uniformly_from_the_union() {
    let mut buffer = ReplayBuffer::new(0.1).unwrap();
    let old: Vec<_> = chunk_samples(&episode(0, 0, 100), 2).unwrap();
    buffer.add_task(0, &old, &mut StdRng::seed_from_u64(0));
    assert_eq!(buffer.len(), 10);
    let current: Vec<_> = chunk_samples(&episode(1, 0, 90), 2).unwrap();
    let mixer = BatchMixer::new(&current, &buffer).unwrap();
    assert_eq!(mixer.len(), 100);
    let mut rng = StdRng::seed_from_u64(1);
    let draws = 200_000;
    let mut from_replay = 0usize;
    for _ in 0..draws / 100 {
        from_replay += mixer
            .batch(100, &mut rng)
            .iter()
            .filter(|s| s.task.index == 0)
            .count();
    }
    // Expected share 10 / 100; binomial sd = sqrt(.1 * .9 / 200000) ~ 0.00067.
    let share = from_replay as f64 / draws as f64;
    assert!((share - 0.1).abs() < 0.004, "replay share {share}");
    let empty = ReplayBuffer::new(0.01).unwrap();
    assert!(BatchMixer::new(&[], &empty).is_err());
}

#[test]
fn knowledge_buffer_samples_without_replacement_and_clears() {
    let samples: Vec<_> = chunk_samples(&episode(0, 0, 50), 2).unwrap();
    let batch: Vec<_> = samples.iter().collect();
    let mut know = KnowledgeBuffer::new();
    know.extend(&batch);
    assert_eq!(know.len(), 50);
    let mut rng = StdRng::seed_from_u64(3);
    let drawn = know.sample(20, &mut rng);
    let frames: BTreeSet<usize> = drawn.iter().map(|s| s.frame).collect();
    assert_eq!(frames.len(), 20, "no repeats");
    assert_eq!(know.sample(500, &mut rng).len(), 50);
    know.clear();
    assert!(know.is_empty());
    assert!(know.sample(5, &mut rng).is_empty());
}

#[test]
fn a_task_without_samples_is_an_error_naming_it() {
    let task = std::sync::Arc::new(stellar_data::Task {
        index: 7,
        instruction: "Open the drawer.".into(),
        name: None,
    });
    let mut buffer = ReplayBuffer::new(0.1).unwrap();
    buffer.add_task(
        0,
        &chunk_samples(&episode(0, 0, 20), 2).unwrap(),
        &mut StdRng::seed_from_u64(0),
    );
    let schedule = stellar_replay::BatchSchedule {
        steps_per_task: 4,
        batch_size: 2,
        n_dp: 2,
        n_max: 4,
        k_know: 3,
    };
    // Replay alone could fill the batches; a task whose every episode was rejected must not
    // silently train on it.
    let err = stellar_replay::TaskPlan::draw(
        task,
        Vec::new(),
        &mut buffer,
        &schedule,
        true,
        &mut StdRng::seed_from_u64(1),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("task 7") && err.contains("Open the drawer."),
        "{err}"
    );
    assert_eq!(buffer.len(), 2, "the buffer is untouched");
}

#[test]
fn a_plan_draws_what_the_mixer_and_the_knowledge_buffer_draw_in_algorithm_order() {
    let old = chunk_samples(&episode(0, 0, 30), 2).unwrap();
    let mut buffer = ReplayBuffer::new(0.1).unwrap();
    buffer.add_task(0, &old, &mut StdRng::seed_from_u64(0));
    let before = buffer.clone();
    let current = chunk_samples(&episode(1, 0, 40), 2).unwrap();
    let schedule = stellar_replay::BatchSchedule {
        steps_per_task: 7,
        batch_size: 5,
        n_dp: 3,
        n_max: 6,
        k_know: 4,
    };
    let task = std::sync::Arc::new(current[0].task.as_ref().clone());
    let plan = stellar_replay::TaskPlan::draw(
        task,
        current.clone(),
        &mut buffer,
        &schedule,
        true,
        &mut StdRng::seed_from_u64(9),
    )
    .unwrap();
    // The same draws by hand, in Algorithm 2's order, from the same stream.
    let mut rng = StdRng::seed_from_u64(9);
    let mixer = BatchMixer::new(&current, &before).unwrap();
    let mut know = KnowledgeBuffer::new();
    let mut updates = Vec::new();
    for step in 0..7 {
        let drawn = mixer.batch(5, &mut rng);
        assert_eq!(plan.batch(step), drawn, "step {step}");
        know.extend(&drawn);
        if step % 3 == 0 && step < 6 {
            updates.push((step, know.sample(4, &mut rng)));
        }
    }
    assert_eq!(plan.updates.len(), updates.len());
    for (u, (step, items)) in updates.into_iter().enumerate() {
        assert_eq!(plan.update(u), Some((step, items)));
    }
    let mut by_hand = before.clone();
    by_hand.add_task(1, &current, &mut rng);
    assert_eq!(
        buffer.task(1),
        by_hand.task(1),
        "the replay share comes last"
    );
    assert_eq!(plan.replay_after, buffer.len());
}
