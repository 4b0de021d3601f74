//! `stellar serve` with its learner in the same process: Meta-World scripted demonstrations
//! (exported by `stellar export`) are recorded as ROS 2 MCAP by the robot sink's log, uploaded
//! over HTTP while the learner follows the served dataset, and the run learns each task as it
//! completes. The success matrix equals a batch `stellar run` on the exported dataset, the
//! served episodes equal the exported ones value for value, and `/v1/status` shows the learner's
//! row of R and K.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use stellar_data::Episode;
use stellar_lerobot::LeRobotDataset;

mod common;
use common::{ok, s, sha256sum, stellar};

const TASKS: [&str; 2] = ["drawer-close-v3", "reach-v3"];
const EPISODES: usize = 2;

fn config(dir: &Path) -> PathBuf {
    common::small_learner(dir, "serve.toml", "episodes_per_task = 3\nmax_steps = 100")
}

fn status(agent: &ureq::Agent, base: &str) -> serde_json::Value {
    let text = agent
        .get(format!("{base}/v1/status"))
        .header("Authorization", "Bearer tok")
        .call()
        .unwrap()
        .body_mut()
        .read_to_string()
        .unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_served_learner_learns_uploaded_tasks_as_a_batch_run_does() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = config(d);
    let src = d.join("exported");
    ok(
        stellar()
            .args(["export", "--no-images", "--tasks", &TASKS.join(",")])
            .args([
                "--episodes-per-task",
                &EPISODES.to_string(),
                "--out",
                &s(&src),
            ])
            .output()
            .unwrap(),
        "stellar export",
    );
    let ds = LeRobotDataset::open(&src).unwrap();
    let fps = ds.spec().fps;
    let names = |key: &str| ds.spec().feature(key).unwrap().names.clone().unwrap();
    let (state_names, action_names) = (names("observation.state"), names("action"));
    let period_ns = (1e9 / f64::from(fps)).round() as u64;
    let episodes: Vec<Episode> = (0..ds.episodes().len())
        .map(|p| ds.read_episode(p).unwrap())
        .collect();

    // The batch run on the exported dataset: the reference.
    let batch = d.join("batch");
    ok(
        stellar()
            .args(["run", "--dataset", &s(&src), "--config", &s(&cfg)])
            .args([
                "--variants",
                "t_stellar",
                "--seeds",
                "0",
                "--out",
                &s(&batch),
            ])
            .args(["--rerun", "none"])
            .output()
            .unwrap(),
        "batch run",
    );

    std::fs::write(
        d.join("tokens.toml"),
        // The operator's token ends the stream (a robot's may not).
        format!(
            "[robots]\nsim-1 = \"sha256:{}\"\n[operators]\nops = \"sha256:{}\"\n",
            sha256sum(b"tok"),
            sha256sum(b"ops-token")
        ),
    )
    .unwrap();
    let served = d.join("served");
    let out = d.join("runs");
    let mut child = stellar()
        .args([
            "serve",
            "--dataset",
            &s(&served),
            "--tokens",
            &s(&d.join("tokens.toml")),
        ])
        .args([
            "--bind",
            "127.0.0.1:0",
            "--fps",
            &format!("{}", fps.round()),
        ])
        .args(["--episodes-per-task", &EPISODES.to_string()])
        .args([
            "--config",
            &s(&cfg),
            "--variants",
            "t_stellar",
            "--seeds",
            "0",
        ])
        .args(["--out", &s(&out), "--rerun", "none"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    lines.read_line(&mut first).unwrap();
    assert!(first.contains("listening on http://"), "{first}");
    let base = first
        .split_whitespace()
        .find(|w| w.contains("://"))
        .unwrap()
        .to_string();
    let stdout = std::thread::spawn(move || {
        let mut rest = String::new();
        std::io::Read::read_to_string(&mut lines, &mut rest).unwrap();
        rest
    });
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();

    // Upload every episode (the first one twice), task after task.
    for (i, ep) in episodes.iter().enumerate() {
        // As a robot records it: JointState state and commands at the control rate.
        let bytes = stellar::fleet::record_episode(
            &d.join(format!("ep{i}.mcap")),
            &ep.task.instruction,
            &ep.frames,
            (&state_names[..], &action_names[..]),
            period_ns,
        )
        .unwrap();
        for _ in 0..(1 + usize::from(i == 0)) {
            let mut resp = agent
                .post(format!("{base}/v1/episodes"))
                .header("Authorization", "Bearer tok")
                .send(&bytes[..])
                .unwrap();
            let code = resp.status().as_u16();
            let body = resp.body_mut().read_to_string().unwrap();
            assert!(code == 201 || code == 200, "{code} {body}");
        }
    }
    // The learner learns both tasks while the service runs; its status shows the rows.
    let started = Instant::now();
    let learner = loop {
        let st = status(&agent, &base);
        if st["learner"]["tasks_learned"] == TASKS.len() {
            break st["learner"].clone();
        }
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "the learner did not learn the tasks: {st}"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let row = learner["latest_r_row"].as_array().unwrap();
    assert_eq!(row.len(), TASKS.len(), "{learner}");
    assert!(
        row.iter()
            .all(|v| (0.0..=1.0).contains(&v.as_f64().unwrap()))
    );
    assert!(
        learner["knowledge_components"].as_u64().unwrap() >= 1,
        "{learner}"
    );
    // End the stream: the learner finishes, and `stellar serve` with it.
    let mut resp = agent
        .post(format!("{base}/v1/tasks/close"))
        .header("Authorization", "Bearer ops-token")
        .send(&b"{\"end\": true}"[..])
        .unwrap();
    assert_eq!(
        resp.status().as_u16(),
        200,
        "{}",
        resp.body_mut().read_to_string().unwrap()
    );
    let started = Instant::now();
    let status_code = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "stellar serve did not end"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let log = stdout.join().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(status_code.success(), "{log}\n{err}");
    assert!(log.contains("stellar serve: stopped"), "{log}");

    // The served dataset holds the exported episodes, value for value, in the same order.
    let got = LeRobotDataset::open(&served).unwrap();
    assert_eq!(got.episodes().len(), episodes.len());
    for (p, want) in episodes.iter().enumerate() {
        let ep = got.read_episode(p).unwrap();
        assert_eq!(ep.task.instruction, want.task.instruction);
        assert_eq!(ep.frames.len(), want.frames.len());
        for (a, b) in ep.frames.iter().zip(&want.frames) {
            assert_eq!(a.state, b.state);
            assert_eq!(a.action, b.action);
        }
    }
    // And the learner learned what the batch run learned.
    let r = |o: &Path| std::fs::read_to_string(o.join("R_t_stellar_seed0.csv")).unwrap();
    assert_eq!(r(&out), r(&batch));
}
