//! `stellar deploy` on real processes: a briefly trained state-only T-Stellar checkpoint
//! (`stellar export` + `stellar run`) deployed to the Meta-World server through the robot
//! sink's loop succeeds on exactly the evaluation rollouts `stellar run` scored as successes
//! (its last row of R, rollout by rollout); the deploy log reads back with the workspace's
//! MCAP reader; the same checkpoint is refused by the G1 (wrong dimensions), and a bad
//! `--safety` file is an error naming the file and the field.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use stellar_mcap::{InstructionSource, RecordingLayout, read_recording};

/// Tasks a briefly trained state-only policy solves sometimes (`pipeline/tests/stream.rs`).
const TASKS: [&str; 2] = ["drawer-close-v3", "reach-v3"];

fn stellar() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_stellar"));
    cmd.current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."));
    cmd
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn ok(out: Output, what: &str) -> String {
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}

/// Exports the tasks and trains T-Stellar on them; returns the run's folder.
fn trained_run(dir: &Path) -> PathBuf {
    let dataset = dir.join("data");
    ok(
        stellar()
            .args(["export", "--no-images", "--tasks", &TASKS.join(",")])
            .args(["--episodes-per-task", "3", "--out", &s(&dataset)])
            .output()
            .unwrap(),
        "stellar export",
    );
    let config = dir.join("deploy.toml");
    std::fs::write(
        &config,
        r#"
        preset = "cw10-cpu"
        [train]
        steps_per_task = 120
        n_dp = 40
        n_max = 120
        k_know = 128
        torch_threads = 1
        [eval]
        episodes_per_task = 4
        max_steps = 100
        "#,
    )
    .unwrap();
    let out = dir.join("run");
    ok(
        stellar()
            .args(["run", "--dataset", &s(&dataset), "--config", &s(&config)])
            .args(["--variants", "t_stellar", "--seeds", "0", "--out", &s(&out)])
            .args(["--rerun", "none"])
            .output()
            .unwrap(),
        "stellar run",
    );
    out
}

#[test]
fn deploying_a_checkpoint_to_metaworld_replays_its_runs_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained_run(dir.path());
    let checkpoints = run.join("checkpoints/t_stellar_seed0");
    let latest = std::fs::read_to_string(checkpoints.join("latest")).unwrap();
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(checkpoints.join(latest.trim()).join("manifest.json")).unwrap(),
    )
    .unwrap();
    // The run's evaluation of its last checkpoint, rollout by rollout (1 = success).
    let samples = manifest["samples"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    let run_row: Vec<Vec<f64>> = samples
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            c.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        })
        .collect();
    assert_eq!(run_row.len(), TASKS.len());

    let out = dir.path().join("deploy");
    let text = ok(
        stellar()
            .args([
                "deploy",
                "--checkpoint",
                &s(&checkpoints),
                "--robot",
                "metaworld",
            ])
            .args(["--out", &s(&out)])
            .output()
            .unwrap(),
        "stellar deploy --robot metaworld",
    );
    println!("{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let tasks = summary["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), TASKS.len(), "{text}");
    let (mut wins, mut losses) = (0, 0);
    for (t, cells) in tasks.iter().zip(&run_row) {
        let deployed: Vec<f64> = t["successes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| if v.as_bool().unwrap() { 1.0 } else { 0.0 })
            .collect();
        assert_eq!(
            &deployed, cells,
            "task {}: deploy vs the run's rollouts\n{text}",
            t["task"]
        );
        assert_eq!(t["success_rate"], t["run_success_rate"], "{text}");
        assert_eq!(t["refused"], 0);
        wins += deployed.iter().filter(|&&v| v == 1.0).count();
        losses += deployed.iter().filter(|&&v| v == 0.0).count();
    }
    // Not a vacuous match: some rollouts succeed, some fail.
    assert!(
        wins > 0 && losses > 0,
        "{wins} successes, {losses} failures\n{text}"
    );

    // The deploy log: every action sent on /metaworld/action, the observations on
    // /joint_states, read back with the workspace's reader.
    let layout = RecordingLayout {
        state_topics: vec!["/joint_states".into()],
        action_topics: vec!["/metaworld/action".into()],
        instruction: InstructionSource::Metadata {
            name: "deploy".into(),
            key: "robot".into(),
        },
        rate_hz: 80.0,
        cameras: Vec::new(),
    };
    let rec = read_recording(&out.join("deploy.mcap"), &layout).unwrap();
    assert_eq!(rec.instruction, "metaworld");
    assert_eq!(rec.action_names, ["dx", "dy", "dz", "gripper"]);
    assert_eq!(rec.state_names.len(), 39);
    let steps: u64 = tasks.iter().map(|t| t["steps"].as_u64().unwrap()).sum();
    assert!(
        rec.frames.len() as u64 >= steps,
        "{} frames, {steps} steps",
        rec.frames.len()
    );
    assert!(
        rec.frames
            .iter()
            .all(|f| f.action.iter().all(|a| (-1.0..=1.0).contains(a)))
    );
    // The Rerun view, checked with the real `rerun` CLI: commands, state, the knowledge
    // component the policy is in, and the events.
    let rerun = stellar_rerun::cli::RerunCli::from_venv(dir.path().join("rerun-config")).unwrap();
    let rrd = out.join("deploy.rrd");
    rerun.verify(&rrd).unwrap();
    let found = rerun.entities(&rrd).unwrap();
    for entity in [
        "/deploy/command/dx",
        "/deploy/command/gripper",
        "/deploy/state/obs_0",
        "/deploy/knowledge_component",
        "/deploy/events",
    ] {
        assert!(
            found.contains_key(entity),
            "{entity} missing: {:?}",
            found.keys()
        );
    }

    // The same checkpoint on the G1: refused, naming both widths.
    let refused = stellar()
        .args(["deploy", "--checkpoint", &s(&checkpoints), "--robot", "g1"])
        .args([
            "--task",
            "Close the drawer.",
            "--out",
            &s(&dir.path().join("g1")),
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("acts in 4 dimensions") && err.contains("16 joints"),
        "{err}"
    );
}

#[test]
fn a_bad_safety_file_is_an_error_naming_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let safety = dir.path().join("safety.toml");
    std::fs::write(&safety, "hold_after_ms = 400\nstop_after_ms = 200\n").unwrap();
    let out = stellar()
        .args(["deploy", "--checkpoint", &s(dir.path()), "--robot", "g1"])
        .args(["--safety", &s(&safety), "--out", &s(&dir.path().join("o"))])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("safety.toml") && err.contains("stop_after_ms"),
        "{err}"
    );
    // A folder that is no checkpoint: named, with what to give instead.
    let out = stellar()
        .args([
            "deploy",
            "--checkpoint",
            &s(dir.path()),
            "--robot",
            "metaworld",
        ])
        .args(["--out", &s(&dir.path().join("o"))])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&s(dir.path())) && err.contains("not a checkpoint"),
        "{err}"
    );
}
