//! A small policy closed loop in a real LIBERO scene through the scorer `stellar run` uses:
//! a task given by instruction only (as LeRobot's LIBERO datasets give it), two rollouts from
//! LIBERO's fixed init states on two server processes, the policy seeing every observation.
//! LIBERO's environment comes from `scripts/libero-env.sh` (created on first use).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Result, bail};
use stellar_data::{Observation, Task};
use stellar_eval::{ChunkPolicy, RolloutSpec, Scorer, SimScorer};
use stellar_sim::{SimClient, SimConfig};

fn libero() -> Result<SimConfig> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scripts/libero-env.sh");
    let out = Command::new("bash").arg(&script).output()?;
    if !out.status.success() {
        bail!(
            "{} failed:\n{}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut cfg = SimConfig::libero();
    cfg.python = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    // Small frames keep the CPU cost of the test down; the layout is LeRobot's.
    cfg.image_size = [64, 64];
    Ok(cfg)
}

/// Lowers the hand: a proportional controller on the end-effector height (state 2) towards
/// `target_z`, gripper open; it records the heights it saw and the cameras it got.
struct Lower {
    target_z: f32,
    seen: Vec<(f32, Vec<String>)>,
}

impl ChunkPolicy for Lower {
    fn act(&mut self, _task: &Task, o: &Observation) -> Result<Vec<Vec<f32>>, String> {
        let z = o.state[2];
        self.seen.push((z, o.images.keys().cloned().collect()));
        let dz = (20.0 * (self.target_z - z)).clamp(-1.0, 1.0);
        Ok(vec![vec![0.0, 0.0, dz, 0.0, 0.0, 0.0, -1.0]; 4])
    }
}

#[test]
fn a_small_policy_runs_closed_loop_in_a_libero_scene() -> Result<()> {
    let cfg = libero()?;
    let started = Instant::now();
    let task = Task {
        index: 0,
        instruction: "open the middle drawer of the cabinet".into(),
        name: None,
    };
    let start = move || {
        SimClient::spawn(&cfg).map_err(|e| stellar_eval::Error::Policy {
            task: "(starting the simulator)".into(),
            message: e.to_string(),
        })
    };
    let spec = RolloutSpec {
        max_steps: 24,
        execute: 0,
    };
    let mut scorer = SimScorer::new(start, 2, spec, 2);
    let mut policy = Lower {
        target_z: 0.9,
        seen: Vec::new(),
    };
    let score = scorer.score(&mut policy, &task)?;
    eprintln!(
        "LIBERO closed loop, 2 rollouts of 24 steps at 64x64 on 2 servers: {:.1?}",
        started.elapsed()
    );
    // The hand is not a drawer-opener: both rollouts run to the limit and fail.
    assert_eq!(score.samples, vec![0.0, 0.0]);
    // 24 steps in chunks of 4: 6 observations per rollout, each with both cameras.
    assert_eq!(policy.seen.len(), 12);
    assert!(
        policy
            .seen
            .iter()
            .all(|(_, cams)| cams == &["image", "wrist_image"]),
        "{:?}",
        policy.seen
    );
    // The policy drives the hand: the height comes closer to the target than it started.
    let first = (policy.seen[0].0 - 0.9).abs();
    let closest = policy
        .seen
        .iter()
        .map(|(z, _)| (z - 0.9).abs())
        .fold(f32::MAX, f32::min);
    assert!(
        closest < first - 0.05,
        "distance to the target height {first} at the start, {closest} at best"
    );
    Ok(())
}
