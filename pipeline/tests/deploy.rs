//! `stellar deploy` on real processes.
//!
//! - Meta-World: a briefly trained state-only T-Stellar checkpoint (`stellar export` +
//!   `stellar run`) deployed to the Meta-World server through the robot sink's loop succeeds
//!   on exactly the evaluation rollouts `stellar run` scored as successes (its last row of R,
//!   rollout by rollout); the deploy log reads back with the workspace's MCAP reader, the
//!   Rerun view with the `rerun` CLI; the same checkpoint is refused by the G1 (wrong
//!   dimensions).
//! - The G1: the kinematic G1 records scripted motions as its demonstrations (through the
//!   deployment loop, as MCAP deploy logs) and uploads them to `stellar serve`, which appends
//!   them to a LeRobot dataset; `stellar run`
//!   learns them (16-d state and action, offline evaluation: the held-out action error beats
//!   the mean action's); `stellar sim-g1` serves the G1 over UDP and `stellar deploy` drives
//!   it with the learned policy through the safety layer: every command the robot received is
//!   in the deploy log and within the G1's limits; a G1 started away from home is driven from
//!   where it is, no joint faster than its limit on any tick, the first included (checked here
//!   from the robot's record, beside the robot's own speed and acceleration checks); a G1
//!   whose state stream stalls is held, then stopped, by the watchdog; one whose state turns
//!   NaN is held and the run ends with its summary; one that never answers is refused before
//!   anything is sent.
//! - A bad `--safety` file is an error naming the file and the field.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use stellar_data::Task;
use stellar_mcap::{InstructionSource, RecordingLayout, read_recording};
use stellar_robot::{
    ChunkSource, Deployment, Embodiment, LocalSimG1, McapLog, RobotObservation, SafetyConfig,
    SimG1, SteppedClock,
};

mod common;
use common::{ok, s, stellar};
// The robot sink's test helpers: its deploy logs read back, as its own tests read them.
#[path = "../../sinks/robot/tests/common/mod.rs"]
mod robot;
use robot::{deploy_events, deploy_log_layout, task_metadata};

/// Tasks a briefly trained state-only policy solves sometimes (`pipeline/tests/stream.rs`).
const TASKS: [&str; 2] = ["drawer-close-v3", "reach-v3"];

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

// The G1.

const INSTRUCTION: &str = "Wave.";
const EPISODES: usize = 4;
/// Ticks of one demonstration: a smooth move over `MOVE` ticks, then a hold.
const TICKS: usize = 60;
const MOVE: usize = 45;

/// A scripted motion: from home to episode `i`'s pose along a raised cosine, then held.
struct Scripted {
    target: Vec<f32>,
    tick: usize,
}

impl ChunkSource for Scripted {
    fn reset(&mut self, _seed: u64) -> Result<(), String> {
        self.tick = 0;
        Ok(())
    }

    fn next_chunk(&mut self, _o: &RobotObservation) -> Result<Vec<Vec<f32>>, String> {
        let row = |k: usize| -> Vec<f32> {
            let w = 0.5 - 0.5 * (std::f32::consts::PI * k.min(MOVE) as f32 / MOVE as f32).cos();
            self.target.iter().map(|t| t * w).collect()
        };
        let chunk = (self.tick..self.tick + 10).map(row).collect();
        self.tick += 10;
        Ok(chunk)
    }
}

/// The G1's demonstrations, as a fleet robot delivers them: each a deploy log of the
/// kinematic G1 driven by a scripted motion (read back here as an episode, for the baseline),
/// uploaded to `stellar serve`, which appends them to a LeRobot dataset while its learner
/// follows it and learns the task; returns the learned checkpoint folder and the episodes in
/// upload order.
fn learn_from_the_fleet(dir: &Path) -> (PathBuf, Vec<stellar_data::Episode>) {
    let g1 = Embodiment::agibot_g1();
    let task = Task {
        index: 0,
        instruction: INSTRUCTION.into(),
        name: None,
    };
    let mut episodes = Vec::new();
    let mut files = Vec::new();
    for i in 0..EPISODES {
        let path = dir.join(format!("demo{i}.mcap"));
        let mut d = Deployment::new(
            g1.clone(),
            SafetyConfig::default(),
            LocalSimG1::new(SimG1::new(g1.clone()).unwrap()),
            Some(McapLog::create(&path).unwrap()),
            SteppedClock::new(),
        )
        .unwrap();
        d.write_metadata("task", task_metadata(INSTRUCTION))
            .unwrap();
        let target: Vec<f32> = (0..16)
            .map(|j| 0.3 + 0.2 * ((i * 16 + j) as f32).sin())
            .collect();
        let mut script = Scripted { target, tick: 0 };
        let out = d
            .run_episode(&mut script, i as u64, TICKS, &mut ())
            .unwrap();
        assert_eq!(
            (out.steps, out.refused, out.holds),
            (TICKS, 0, 0),
            "{out:?}"
        );
        assert!(d.robot().sim().violations().is_empty());
        d.finish().unwrap();
        let rec = read_recording(&path, &deploy_log_layout(&g1)).unwrap();
        assert!(rec.frames.len() >= TICKS);
        episodes.push(rec.into_episode(i, task.clone()));
        files.push(path);
    }
    let root = dir.join("g1data");
    upload_to_fleet_service(dir, &root, &g1, &files);
    (dir.join("run/checkpoints/t_stellar_seed0"), episodes)
}

/// Uploads `files` to a `stellar serve` of `root` (one robot and one operator, their tokens
/// stored hashed by coreutils' `sha256sum`) whose learner follows the dataset (state-only
/// 16-d G1, evaluated offline on held-out episodes); once the task is in, the operator ends
/// the stream and the test waits for the learner to finish (the service stops with it).
fn upload_to_fleet_service(dir: &Path, root: &Path, g1: &Embodiment, files: &[PathBuf]) {
    // The robot uploads; only an operator ends the stream.
    let (token, operator) = ("g1-token", "ops-token");
    let hash = |secret: &str| {
        let hashed = Command::new("sh")
            .args([
                "-c",
                &format!("printf %s {secret} | sha256sum | cut -c1-64"),
            ])
            .output()
            .unwrap();
        String::from_utf8(hashed.stdout).unwrap().trim().to_string()
    };
    let tokens = dir.join("tokens.toml");
    std::fs::write(
        &tokens,
        format!(
            "[robots]\nsim-g1 = \"sha256:{}\"\n[operators]\nops = \"sha256:{}\"\n",
            hash(token),
            hash(operator)
        ),
    )
    .unwrap();
    let mut child = stellar()
        .args(["serve", "--dataset", &s(root), "--tokens", &s(&tokens)])
        .args(["--bind", "127.0.0.1:0", "--fps", "30"])
        .args(["--episodes-per-task", &EPISODES.to_string()])
        .args(["--action-topic", &g1.command_topics().join(",")])
        .args(["--config", &s(&learner_config(dir))])
        .args(["--variants", "t_stellar", "--seeds", "0"])
        .args(["--out", &s(&dir.join("run")), "--rerun", "none"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    stdout.read_line(&mut first).unwrap();
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    let base = first
        .split_whitespace()
        .find(|w| w.contains("://"))
        .unwrap_or_else(|| panic!("stellar serve said {first:?}"))
        .to_string();
    let robot = stellar::fleet::Uploader::new(&base, token, None).unwrap();
    for f in files {
        let up = robot.upload(&std::fs::read(f).unwrap()).unwrap();
        assert!(!up.duplicate);
    }
    // Acknowledged is durable; appended is once the status counts it in the dataset.
    let agent = ureq::Agent::new_with_defaults();
    let started = std::time::Instant::now();
    loop {
        let mut resp = agent
            .get(format!("{base}/v1/status"))
            .header("Authorization", format!("Bearer {token}"))
            .call()
            .unwrap();
        let status: serde_json::Value =
            serde_json::from_str(&resp.body_mut().read_to_string().unwrap()).unwrap();
        let t = &status["tasks"][0];
        if t["episodes"] == EPISODES && t["pending"] == 0 {
            assert_eq!(t["state"], "closed", "{status}");
            break;
        }
        assert!(started.elapsed().as_secs() < 60, "not appended: {status}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // No more tasks: the learner ends once it has learned this one, and the service with it.
    let resp = agent
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", format!("Bearer {operator}"))
        .send(r#"{"end": true}"#)
        .unwrap();
    assert_eq!(resp.status(), 200);
    let started = std::time::Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "stellar serve (with its learner) failed");
            break;
        }
        assert!(
            started.elapsed().as_secs() < 900,
            "the served learner did not finish"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// The offline error of always predicting the training episodes' mean action, on the
/// held-out (last) episode: the baseline a learned policy must beat.
fn mean_action_error(episodes: &[stellar_data::Episode]) -> f64 {
    let (train, held) = episodes.split_at(episodes.len() - 1);
    let frames: Vec<&Vec<f32>> = train
        .iter()
        .flat_map(|e| &e.frames)
        .map(|f| &f.action)
        .collect();
    let dims = frames[0].len();
    let mean: Vec<f64> = (0..dims)
        .map(|j| frames.iter().map(|a| f64::from(a[j])).sum::<f64>() / frames.len() as f64)
        .collect();
    let values: Vec<f64> = held[0]
        .frames
        .iter()
        .flat_map(|f| {
            f.action
                .iter()
                .zip(&mean)
                .map(|(a, m)| (f64::from(*a) - m).powi(2))
        })
        .collect();
    values.iter().sum::<f64>() / values.len() as f64
}

/// The run's offline action error on its one task.
fn learned_error(run: &Path) -> f64 {
    let csv = std::fs::read_to_string(run.join("R_t_stellar_seed0.csv")).unwrap();
    assert!(csv.starts_with("# measure: action_error"), "{csv}");
    let row = csv.lines().find(|l| l.starts_with("1,")).unwrap();
    row.split(',').nth(1).unwrap().parse().unwrap()
}

/// The served learner's configuration: the G1 has no simulator here, so it is scored offline.
fn learner_config(dir: &Path) -> PathBuf {
    let config = dir.join("g1.toml");
    std::fs::write(
        &config,
        r#"
        preset = "cw10-cpu"
        [train]
        steps_per_task = 400
        n_dp = 100
        n_max = 400
        k_know = 64
        torch_threads = 1
        [eval]
        mode = "offline"
        "#,
    )
    .unwrap();
    config
}

/// A start pose well away from home on every joint: arms at 70% of one limit or the other,
/// grippers at 0.8.
fn away_from_home(g1: &Embodiment) -> Vec<(String, f64)> {
    g1.joints()
        .enumerate()
        .map(|(i, j)| {
            let p = if j.lower >= 0.0 {
                0.8
            } else if i % 2 == 0 {
                0.7 * j.upper
            } else {
                0.7 * j.lower
            };
            (j.name.clone(), p)
        })
        .collect()
}

/// The commands of a `sim-g1 --record`, one entry per tick (stamp), in embodiment joint order.
fn ticks_of(rec: &serde_json::Value, g1: &Embodiment) -> Vec<(u64, Vec<f64>)> {
    let mut ticks: BTreeMap<u64, BTreeMap<String, f64>> = BTreeMap::new();
    for c in rec["commands"].as_array().unwrap() {
        let tick = ticks.entry(c["stamp_ns"].as_u64().unwrap()).or_default();
        for (n, p) in c["names"]
            .as_array()
            .unwrap()
            .iter()
            .zip(c["positions"].as_array().unwrap())
        {
            tick.insert(n.as_str().unwrap().to_string(), p.as_f64().unwrap());
        }
    }
    ticks
        .into_iter()
        .map(|(stamp, m)| (stamp, g1.joints().map(|j| m[&j.name]).collect()))
        .collect()
}

/// Starts `stellar sim-g1` on a free port; returns the process and its address.
fn sim_g1(args: &[&str]) -> (Child, String) {
    let mut child = stellar()
        .args(["sim-g1", "--bind", "127.0.0.1:0"])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    // Keep reading, so its last lines do not meet a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    let addr = line
        .trim()
        .strip_prefix("sim-g1: listening on ")
        .unwrap_or_else(|| panic!("sim-g1 said {line:?}"))
        .to_string();
    (child, addr)
}

/// SIGTERM (so it writes its record), then waits.
fn stop(mut child: Child) {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    assert!(child.wait().unwrap().success());
}

/// `stellar deploy --robot g1` of `checkpoint` to the G1 at `addr` for at most `steps`
/// actions; returns its output and `summary.json`'s task record.
fn deploy_g1(
    checkpoint: &Path,
    addr: &str,
    steps: usize,
    safety: &Path,
    out: &Path,
) -> (String, serde_json::Value) {
    let text = ok(
        stellar()
            .args(["deploy", "--checkpoint", &s(checkpoint), "--robot", "g1"])
            .args(["--connect", addr, "--task", INSTRUCTION])
            .args(["--max-steps", &steps.to_string()])
            .args(["--safety", &s(safety), "--out", &s(out)])
            .output()
            .unwrap(),
        "stellar deploy --robot g1",
    );
    println!("{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (text, summary["tasks"][0].clone())
}

#[test]
fn a_policy_learned_on_the_g1_drives_it_within_its_limits_and_is_stopped_when_it_stalls() {
    let dir = tempfile::tempdir().unwrap();
    let (checkpoint, episodes) = learn_from_the_fleet(dir.path());
    // The 16-d policy learned something: its held-out action error beats the mean action's.
    let (learned, baseline) = (
        learned_error(&dir.path().join("run")),
        mean_action_error(&episodes),
    );
    println!("offline action error: learned {learned:.5}, mean-action baseline {baseline:.5}");
    assert!(
        learned < baseline,
        "learned {learned}, mean action {baseline}"
    );
    // A generous watchdog: a debug build's policy may take a while per chunk.
    let safety = dir.path().join("safety.toml");
    std::fs::write(&safety, "hold_after_ms = 2000\nstop_after_ms = 4000\n").unwrap();

    let record = dir.path().join("sim.json");
    let (sim, addr) = sim_g1(&["--record", &s(&record)]);
    let out = dir.path().join("deploy");
    let (text, t) = deploy_g1(&checkpoint, &addr, 40, &safety, &out);
    std::thread::sleep(std::time::Duration::from_millis(300));
    stop(sim);
    assert_eq!(t["steps"], 40, "{text}");
    assert_eq!(t["refused"], 0, "{text}");
    assert!(t["stopped"].as_array().unwrap().is_empty(), "{text}");

    // What the robot received: within its limits, and exactly what the deploy log holds.
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(
        rec["violations"].as_array().unwrap().is_empty(),
        "{}",
        rec["violations"]
    );
    let g1 = Embodiment::agibot_g1();
    let commands = rec["commands"].as_array().unwrap();
    assert_eq!(commands.len(), 40 * g1.groups.len());
    let log = read_recording(&out.join("deploy.mcap"), &deploy_log_layout(&g1)).unwrap();
    assert_eq!(log.instruction, INSTRUCTION);
    assert_eq!(log.action_names.len(), 16);
    // Message by message (the workspace's CDR codec), the log's commands are the robot's.
    let bytes = std::fs::read(out.join("deploy.mcap")).unwrap();
    let topics = g1.command_topics();
    let logged: Vec<(String, i64, Vec<f64>)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| topics.contains(&m.channel.topic))
        .map(|m| {
            let js = stellar_ros2::decode_joint_state(&m.data).unwrap();
            (m.channel.topic.clone(), js.stamp_ns, js.position)
        })
        .collect();
    let received: Vec<(String, i64, Vec<f64>)> = commands
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["stamp_ns"].as_i64().unwrap(),
                c["positions"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect(),
            )
        })
        .collect();
    assert_eq!(logged, received);
    let last: Vec<f64> = received[received.len() - g1.groups.len()..]
        .iter()
        .flat_map(|(_, _, p)| p.clone())
        .collect();
    // The policy moved the arms off home (it learned the demonstrations' direction).
    assert!(last.iter().take(14).any(|v| v.abs() > 0.01), "{last:?}");
    assert!(out.join("deploy.rrd").is_file());

    // Started away from home: every joint's step on every tick, the first from the start
    // pose included, within its speed limit; the robot's own checks (position, speed,
    // acceleration) found nothing either.
    let start = away_from_home(&g1);
    let pose: Vec<String> = start.iter().map(|(n, p)| format!("{n}={p}")).collect();
    let record = dir.path().join("away.json");
    let (sim, addr) = sim_g1(&["--start-pose", &pose.join(","), "--record", &s(&record)]);
    let out = dir.path().join("deploy-away");
    let (text, t) = deploy_g1(&checkpoint, &addr, 40, &safety, &out);
    std::thread::sleep(std::time::Duration::from_millis(300));
    stop(sim);
    assert_eq!(t["steps"], 40, "{text}");
    assert_eq!(t["refused"], 0, "{text}");
    assert!(t["stopped"].as_array().unwrap().is_empty(), "{text}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(
        rec["violations"].as_array().unwrap().is_empty(),
        "{}",
        rec["violations"]
    );
    let ticks = ticks_of(&rec, &g1);
    assert_eq!(ticks.len(), 40);
    let period = 1.0 / g1.control_rate_hz;
    let joints: Vec<_> = g1.joints().collect();
    let mut before: Vec<f64> = start.iter().map(|(_, p)| *p).collect();
    let mut before_ns: Option<u64> = None;
    for (stamp, positions) in &ticks {
        // Over the time since the last command, at most a period (the first: a period from
        // rest at the start pose).
        let dt = before_ns.map_or(period, |b| ((stamp - b) as f64 * 1e-9).min(period));
        for (j, joint) in joints.iter().enumerate() {
            let speed = (positions[j] - before[j]).abs() / dt;
            assert!(
                speed <= joint.max_velocity * (1.0 + 1e-6),
                "tick at {stamp} ns, `{}`: {speed} rad/s, limit {}",
                joint.name,
                joint.max_velocity
            );
        }
        before.clone_from(positions);
        before_ns = Some(*stamp);
    }
    // The first command moved from the start pose, one acceleration step at most: not toward
    // home in one jump.
    let first = &ticks[0].1;
    for (j, joint) in joints.iter().enumerate() {
        let step = (first[j] - start[j].1).abs();
        assert!(
            step <= joint.max_acceleration.unwrap() * period * period * (1.0 + 1e-6),
            "`{}`: first step {step}",
            joint.name
        );
    }

    // A G1 whose state turns NaN after 10 ticks: held once, the event logged, the run ended
    // cleanly with its summary.
    let record = dir.path().join("nan.json");
    let (sim, addr) = sim_g1(&[
        "--fault",
        "nan",
        "--fault-after",
        "10",
        "--record",
        &s(&record),
    ]);
    let out = dir.path().join("deploy-nan");
    let (text, t) = deploy_g1(&checkpoint, &addr, 1000, &safety, &out);
    stop(sim);
    let stopped = t["stopped"][0].as_str().unwrap_or_default();
    assert!(
        stopped.contains("bad robot state") && stopped.contains("NaN"),
        "{text}"
    );
    assert_eq!(t["holds"], 1, "{text}");
    assert!((9..1000).contains(&t["steps"].as_u64().unwrap()), "{text}");
    let events = deploy_events(&out.join("deploy.mcap"));
    assert_eq!(
        events.iter().filter(|e| e["event"] == "bad_state").count(),
        1,
        "{events:?}"
    );
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(
        rec["violations"].as_array().unwrap().is_empty(),
        "{}",
        rec["violations"]
    );

    // A G1 that never answers: refused before anything is sent, naming the robot.
    let record = dir.path().join("silent.json");
    let (sim, addr) = sim_g1(&["--stall-after", "0", "--record", &s(&record)]);
    let refused = stellar()
        .args(["deploy", "--checkpoint", &s(&checkpoint), "--robot", "g1"])
        .args(["--connect", &addr, "--task", INSTRUCTION])
        .args(["--out", &s(&dir.path().join("deploy-silent"))])
        .output()
        .unwrap();
    stop(sim);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains(&addr) && err.contains("cannot start") && err.contains("no state"),
        "{err}"
    );
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(rec["commands"].as_array().unwrap().is_empty(), "{rec}");

    // A G1 whose state stream stalls after 15 ticks: held, then stopped, by the watchdog.
    let safety = dir.path().join("stall.toml");
    std::fs::write(&safety, "hold_after_ms = 1000\nstop_after_ms = 2000\n").unwrap();
    let record = dir.path().join("stalled.json");
    let (sim, addr) = sim_g1(&["--stall-after", "15", "--record", &s(&record)]);
    let out = dir.path().join("deploy-stalled");
    let (text, t) = deploy_g1(&checkpoint, &addr, 1000, &safety, &out);
    stop(sim);
    let stopped = t["stopped"][0].as_str().unwrap_or_default();
    assert!(stopped.contains("watchdog"), "{text}");
    // About a second of holds at 30 Hz (hold_after to stop_after), after the policy's steps.
    let holds = t["holds"].as_u64().unwrap();
    assert!((25..=35).contains(&holds), "{holds} holds\n{text}");
    assert!(t["steps"].as_u64().unwrap() >= 15, "{text}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(
        rec["violations"].as_array().unwrap().is_empty(),
        "{}",
        rec["violations"]
    );
}
