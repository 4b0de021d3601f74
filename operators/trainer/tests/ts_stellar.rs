//! TS-Stellar in the trainer: two tasks of synthetic demonstrations (cut into chunk samples by
//! the real `chunk_samples`, instructions embedded by the real MiniLM) are learned in order;
//! the skill HDP gets one group per task and keeps task 0's after task 1; the policy's KL is
//! taken against the current task's skill mixture (checked against a float64 reference of the
//! mixture KL); the whole run is deterministic for a seed.
//! Needs the project venv for MiniLM (scripts/bootstrap.sh).
#![allow(clippy::unwrap_used)]
#![allow(clippy::needless_range_loop)] // index arithmetic mirrors the KL formula

use std::collections::BTreeMap;

use stellar_data::{Episode, Frame, Image, Task};
use stellar_knowledge::{KnowledgeConfig, KnowledgeSnapshot};
use stellar_policy::{
    CachedTextEncoder, CameraConfig, CameraKind, DataSpec, MiniLm, PolicyConfig, Variant,
};
use stellar_replay::{ChunkSample, chunk_samples};
use stellar_trainer::{ContinualTrainer, TaskLog, TrainerConfig, observation, training_batch};

const STEPS: usize = 16;

fn spec() -> DataSpec {
    DataSpec {
        action_dim: 4,
        proprio_dim: 6,
        cameras: vec![
            CameraConfig {
                name: "front".into(),
                kind: CameraKind::Static,
                height: 32,
                width: 32,
            },
            CameraConfig {
                name: "wrist".into(),
                kind: CameraKind::Wrist,
                height: 24,
                width: 24,
            },
        ],
    }
}

fn task(index: usize) -> Task {
    let (instruction, name) = [
        ("Push the red block to the left.", "push-left"),
        ("Lift the blue cup off the table.", "lift-cup"),
    ][index];
    Task {
        index,
        instruction: instruction.into(),
        name: Some(name.into()),
    }
}

/// An image of one colour per task with a bright square that moves with time.
fn image(h: usize, w: usize, task: usize, t: usize) -> Image {
    let mut data = vec![0u8; h * w * 3];
    let (cx, cy) = ((t * 2) % w, (t + 4 * task) % h);
    for y in 0..h {
        for x in 0..w {
            let px = &mut data[(y * w + x) * 3..(y * w + x) * 3 + 3];
            px[task * 2] = 180;
            if x.abs_diff(cx) < 3 && y.abs_diff(cy) < 3 {
                px.fill(255);
            }
        }
    }
    Image::new(h, w, 3, data).unwrap()
}

/// Episode `e` of task `task`: 14 frames of a smooth, task-specific trajectory.
fn episode(task_index: usize, e: usize) -> Episode {
    let frames = (0..14)
        .map(|t| {
            let phase = t as f32 * 0.3 + e as f32 * 0.1;
            let sign = if task_index == 0 { 1.0 } else { -1.0 };
            let state: Vec<f32> = (0..6)
                .map(|i| sign * (phase + i as f32).sin() * 0.5)
                .collect();
            let action = vec![
                sign * phase.cos() * 0.8,
                sign * phase.sin() * 0.8,
                0.5 * sign,
                (phase * 2.0).cos() * 0.3,
            ];
            let images = BTreeMap::from([
                ("front".to_string(), image(32, 32, task_index, t + e)),
                ("wrist".to_string(), image(24, 24, task_index, 2 * t)),
            ]);
            Frame {
                frame_index: t,
                timestamp: t as f32 * 0.1,
                state,
                action,
                images,
            }
        })
        .collect();
    Episode {
        index: task_index * 10 + e,
        task: task(task_index),
        frames,
        success: Some(true),
        metadata: BTreeMap::new(),
    }
}

fn samples(task_index: usize, chunk: usize) -> Vec<ChunkSample> {
    (0..3)
        .flat_map(|e| chunk_samples(&episode(task_index, e), chunk).unwrap())
        .collect()
}

fn policy_cfg() -> PolicyConfig {
    PolicyConfig::cpu_small(spec(), Variant::TsStellar)
}

fn knowledge_cfg() -> KnowledgeConfig {
    KnowledgeConfig {
        birth_threshold: Some(8),
        ..KnowledgeConfig::default()
    }
}

fn trainer_cfg() -> TrainerConfig {
    TrainerConfig {
        schedule: stellar_replay::BatchSchedule {
            steps_per_task: STEPS,
            batch_size: 8,
            n_dp: 5,
            n_max: STEPS,
            k_know: 64,
        },
        lr: 1e-3,
        lr_schedule: Default::default(),
        weight_decay: 0.0,
        grad_clip: 1.0,
        replay_fraction: 0.25,
        torch_threads: 0,
        lora: Default::default(),
        seed: 11,
        checkpoint_every: 0,
    }
}

fn minilm() -> MiniLm {
    MiniLm::from_dir(
        &stellar_policy::text::minilm_model_dir().unwrap(),
        tch::Device::Cpu,
    )
    .unwrap()
}

/// The trainer, each task's log, each step's total loss, task 0's skill latents as task 0
/// left them, and each task's denoising loss (before, after) learning it.
type Run = (
    ContinualTrainer<MiniLm>,
    Vec<TaskLog>,
    Vec<Vec<f64>>,
    ndarray::Array2<f64>,
    Vec<(f64, f64)>,
);

fn cameras() -> Vec<String> {
    vec!["front".to_string(), "wrist".to_string()]
}

/// Score-matching loss on 12 of `task`'s samples at a fixed noise level, with torch's
/// generator seeded so that before and after see the same noise.
fn denoise_loss(
    trainer: &ContinualTrainer<MiniLm>,
    text: &mut CachedTextEncoder<MiniLm>,
    task_index: usize,
) -> f64 {
    let chunk = policy_cfg().chunk as usize;
    let s = samples(task_index, chunk);
    let refs: Vec<&ChunkSample> = s.iter().step_by(3).take(12).collect();
    let batch = training_batch(&refs, &cameras(), text, tch::Device::Cpu).unwrap();
    let sigma = tch::Tensor::full(
        [refs.len() as i64],
        0.5,
        (tch::Kind::Float, tch::Device::Cpu),
    );
    tch::manual_seed(123);
    let (_, terms) = tch::no_grad(|| trainer.policy().forward_at(&batch, Some(&sigma))).unwrap();
    terms.sm
}

/// Learns both tasks (see [`Run`]).
fn learn_two() -> Run {
    let mut trainer =
        ContinualTrainer::new(policy_cfg(), knowledge_cfg(), minilm(), trainer_cfg()).unwrap();
    let chunk = policy_cfg().chunk as usize;
    let mut logs = Vec::new();
    let mut losses = Vec::new();
    let mut task0 = ndarray::Array2::zeros((0, 0));
    let mut text = CachedTextEncoder::new(minilm());
    let mut denoise = Vec::new();
    for t in 0..2 {
        let before = denoise_loss(&trainer, &mut text, t);
        let mut steps = Vec::new();
        let log = trainer
            .learn_task(&task(t), &samples(t, chunk), &mut |s| {
                steps.push(s.loss.total)
            })
            .unwrap();
        if t == 0 {
            let skills = trainer.skills().unwrap();
            assert_eq!(
                skills.tasks(),
                vec![0],
                "after task 0 only its group exists"
            );
            task0 = skills.latents(0).unwrap().clone();
        }
        logs.push(log);
        losses.push(steps);
        denoise.push((before, denoise_loss(&trainer, &mut text, t)));
    }
    (trainer, logs, losses, task0, denoise)
}

/// log N(z | m, diag v) + ln w, per component.
fn log_joint(z: &[f64], s: &KnowledgeSnapshot) -> Vec<f64> {
    let total: f64 = s.weights.iter().sum();
    (0..s.k)
        .map(|k| {
            let mut l = (s.weights[k] / total).ln();
            for d in 0..s.d {
                let v = s.variances[k][d];
                l -= 0.5
                    * ((z[d] - s.means[k][d]).powi(2) / v
                        + v.ln()
                        + (2.0 * std::f64::consts::PI).ln());
            }
            l
        })
        .collect()
}

/// sum_k p_k(mu) KL(N(mu, diag exp(lv)) || N(m_k, diag v_k)), the reference of the policy's
/// mixture KL (z = mu at evaluation).
fn mixture_kl(mu: &[f64], lv: &[f64], s: &KnowledgeSnapshot) -> f64 {
    let lj = log_joint(mu, s);
    let max = lj.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let norm: f64 = lj.iter().map(|l| (l - max).exp()).sum();
    (0..s.k)
        .map(|k| {
            let p = (lj[k] - max).exp() / norm;
            let kl: f64 = (0..s.d)
                .map(|d| {
                    let v = s.variances[k][d];
                    v.ln() - lv[d] + (lv[d].exp() + (mu[d] - s.means[k][d]).powi(2)) / v - 1.0
                })
                .sum::<f64>()
                * 0.5;
            p * kl
        })
        .sum()
}

fn rows(t: &tch::Tensor) -> Vec<Vec<f64>> {
    let t = t.to_kind(tch::Kind::Double).contiguous();
    let d = t.size()[1] as usize;
    let flat: Vec<f64> = Vec::<f64>::try_from(t.view([-1])).unwrap();
    flat.chunks(d).map(<[f64]>::to_vec).collect()
}

/// The policy's batch KL on `obs`, and the reference with the given skill prior (task prior
/// from the trainer's DP).
fn kl_and_reference(
    trainer: &ContinualTrainer<MiniLm>,
    obs: &stellar_policy::Observation,
    skill_prior: &KnowledgeSnapshot,
) -> (f64, f64) {
    let policy = trainer.policy();
    let e = policy.embed(obs).unwrap();
    let vae = tch::no_grad(|| policy.encode_latent(&e, false)).unwrap();
    let task_prior = trainer.knowledge().unwrap().snapshot().unwrap();
    let (mt, lt) = (rows(&vae.levels[0].mu), rows(&vae.levels[0].logvar));
    let (ms, ls) = (rows(&vae.levels[1].mu), rows(&vae.levels[1].logvar));
    let b = mt.len();
    let reference: f64 = (0..b)
        .map(|i| mixture_kl(&mt[i], &lt[i], &task_prior) + mixture_kl(&ms[i], &ls[i], skill_prior))
        .sum::<f64>()
        / b as f64;
    (vae.kl.double_value(&[]), reference)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-3 * b.abs().max(1.0)
}

#[test]
fn ts_stellar_learns_two_tasks_with_a_skill_hdp_per_task() {
    let (mut trainer, logs, losses, task0, denoise) = learn_two();
    let chunk = policy_cfg().chunk as usize;

    // It learned: every step's loss is finite, each task's denoising loss at a fixed noise
    // level fell while learning it, and replay holds both tasks' shares.
    for l in &losses {
        assert_eq!(l.len(), STEPS);
        assert!(l.iter().all(|v| v.is_finite()));
    }
    for (t, (before, after)) in denoise.iter().enumerate() {
        assert!(
            after < before,
            "task {t}: denoising loss {before} -> {after}"
        );
    }
    assert!(trainer.replay().len() >= 2);

    // Updates at steps 0, 5, 10, 15 of each task, each with the task's skill mixture.
    for log in &logs {
        assert_eq!(log.knowledge.len(), 4);
        assert_eq!(log.skill_priors.len(), 4);
    }
    let skills = trainer.skills().unwrap();
    assert_eq!(skills.tasks(), vec![0, 1], "one HDP group per task");
    assert_eq!((skills.group_of(0), skills.group_of(1)), (Some(0), Some(1)));
    let model = skills.model().unwrap();
    assert_eq!(model.theta.nrows(), 2);
    assert_eq!(
        model.resp.nrows(),
        2 * 64,
        "task 0's latents persist beside task 1's"
    );
    assert!(skills.k() >= 1 && skills.k() <= 32);
    // The last update installed task 1's group mixture; its log records exactly that.
    let g1 = skills.snapshot_for(1).unwrap().unwrap();
    let g0 = skills.snapshot_for(0).unwrap().unwrap();
    assert_eq!(logs[1].skill_priors.last(), Some(&g1));
    let w = model.group_weights();
    assert_eq!(g1.weights, w.row(1).to_vec());
    assert_eq!(g0.weights, w.row(0).to_vec());
    // Task 0's group persists unchanged through task 1 (64 latents of D = 10).
    assert_eq!(skills.latents(0).unwrap().dim(), (64, 10));
    assert_eq!(skills.latents(0), Some(&task0));

    // The skill KL is taken against the current task's mixture: the policy's KL equals the
    // float64 reference with task 1's group prior, and not the N(0, I) prior it started with.
    let mut text = CachedTextEncoder::new(minilm());
    let probe = samples(1, chunk);
    let refs: Vec<&ChunkSample> = probe.iter().take(12).collect();
    let obs = observation(&refs, &cameras(), &mut text, tch::Device::Cpu).unwrap();
    let (kl, want) = kl_and_reference(&trainer, &obs, &g1);
    assert!(close(kl, want), "policy KL {kl} vs reference {want}");
    let standard = KnowledgeSnapshot {
        k: 1,
        counts: vec![1.0],
        means: vec![vec![0.0; 10]],
        variances: vec![vec![1.0; 10]],
        covariances: None,
        weights: vec![1.0],
        ids: Vec::new(),
        slots: Vec::new(),
        ..g1.clone()
    };
    let (_, with_standard) = kl_and_reference(&trainer, &obs, &standard);
    assert!(
        (kl - with_standard).abs() > 1e-3 * kl.abs().max(1.0),
        "the skill prior must change the KL: {kl} vs N(0, I) {with_standard}"
    );
    // Switching to task 0's mixture (as evaluation of task 0 does) follows group 0.
    trainer.use_skill_prior_of(0).unwrap();
    let (kl0, want0) = kl_and_reference(&trainer, &obs, &g0);
    assert!(
        close(kl0, want0),
        "task 0 prior: KL {kl0} vs reference {want0}"
    );
    trainer.use_skill_prior_of(1).unwrap();

    // Deterministic for a seed: a second run gives the same losses and knowledge.
    let (again, logs2, losses2, _, denoise2) = learn_two();
    assert_eq!(losses, losses2);
    assert_eq!(denoise, denoise2);
    assert_eq!(logs[1].skill_priors, logs2[1].skill_priors);
    assert_eq!(
        trainer.knowledge().unwrap().snapshot(),
        again.knowledge().unwrap().snapshot()
    );
}
