//! A simulated fleet against the real service and its learner: `stellar fleet-sim` starts 4
//! robot clients (each with its own Meta-World server) that record scripted-expert episodes of
//! 3 tasks as ROS 2 MCAP and upload them over HTTP, some twice; `stellar serve` (ingestion and
//! learner in one process) is killed (SIGKILL) in the middle and restarted on the same address
//! while the robots retry, and its learner goes on from its last checkpoint. The dataset ends
//! with exactly the expected episodes, in task order, every episode's decoded values equal the
//! values its robot recorded beside the upload, and the learner has a row of R per task.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use stellar_lerobot::LeRobotDataset;

mod common;
use common::sha256sum;

const TASKS: [&str; 3] = ["reach-v3", "drawer-close-v3", "button-press-topdown-v3"];
const ROBOTS: usize = 4;
const EPISODES: usize = 4;
/// The operator's token (`[operators] ops`): it reads the whole fleet's status and ends the
/// stream, which a robot's token may not.
const OPS: &str = "ops-token";

/// A learner small enough for a test, evaluated on 2 rollouts per task.
fn learner_config(d: &Path) -> std::path::PathBuf {
    common::small_learner(
        d,
        "learner.toml",
        "episodes_per_task = 2\nmax_steps = 100\nworkers = 1",
    )
}

/// `stellar serve` with its learner; what it prints is collected in `log`.
fn serve(d: &Path, port: u16, log: &Arc<Mutex<String>>) -> Child {
    let mut child = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .args(["serve", "--dataset", d.join("dataset").to_str().unwrap()])
        .args(["--tokens", d.join("tokens.toml").to_str().unwrap()])
        .args(["--bind", &format!("127.0.0.1:{port}"), "--fps", "80"])
        .args(["--episodes-per-task", &EPISODES.to_string()])
        .args(["--config", learner_config(d).to_str().unwrap()])
        .args(["--variants", "t_stellar", "--seeds", "0", "--rerun", "none"])
        .args(["--out", d.join("runs").to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    lines.read_line(&mut first).unwrap();
    assert!(first.contains("listening on"), "{first}");
    let log = Arc::clone(log);
    // Drained, so that the learner never blocks on a full pipe.
    std::thread::spawn(move || {
        for line in lines.lines().map_while(Result::ok) {
            let mut l = log.lock().unwrap();
            l.push_str(&line);
            l.push('\n');
        }
    });
    child
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into()
}

fn status(port: u16) -> Option<serde_json::Value> {
    let mut resp = agent()
        .get(format!("http://127.0.0.1:{port}/v1/status"))
        .header("Authorization", format!("Bearer {OPS}"))
        .call()
        .ok()?;
    serde_json::from_str(&resp.body_mut().read_to_string().ok()?).ok()
}

#[test]
fn four_robots_three_tasks_duplicates_and_a_server_restart() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut tokens = String::from("[robots]\n");
    let mut robots = Vec::new();
    for i in 1..=ROBOTS {
        let token = format!("token-{i}");
        tokens.push_str(&format!(
            "sim-{i} = \"sha256:{}\"\n",
            sha256sum(token.as_bytes())
        ));
        robots.push(format!("sim-{i}={token}"));
    }
    tokens.push_str(&format!(
        "[operators]\nops = \"sha256:{}\"\n",
        sha256sum(OPS.as_bytes())
    ));
    std::fs::write(d.join("tokens.toml"), tokens).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let first_log = Arc::new(Mutex::new(String::new()));
    let mut server = serve(d, port, &first_log);

    let records = d.join("recorded");
    let mut fleet = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .args(["fleet-sim", "--server", &format!("http://127.0.0.1:{port}")])
        .args(["--robot", &robots.join(","), "--tasks", &TASKS.join(",")])
        .args(["--episodes-per-task", &EPISODES.to_string()])
        .args(["--duplicate-every", "3", "--retry-for", "120"])
        .args(["--record-dir", records.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // Once the first task's episodes are in, kill the service and restart it.
    let started = Instant::now();
    loop {
        if let Some(st) = status(port) {
            let n = st["dataset_episodes"].as_u64().unwrap() + st["pending"].as_u64().unwrap();
            if n >= EPISODES as u64 {
                break;
            }
        }
        assert!(fleet.try_wait().unwrap().is_none(), "fleet-sim ended early");
        assert!(started.elapsed() < Duration::from_secs(600), "no uploads");
        std::thread::sleep(Duration::from_millis(100));
    }
    server.kill().unwrap();
    server.wait().unwrap();
    // Whether the learner had finished a task before the kill: then the restart resumes.
    let checkpointed = d.join("runs/checkpoints/t_stellar_seed0/latest").is_file();
    std::thread::sleep(Duration::from_millis(1500));
    let second_log = Arc::new(Mutex::new(String::new()));
    let mut server = serve(d, port, &second_log);

    let out = {
        let started = Instant::now();
        while fleet.try_wait().unwrap().is_none() {
            assert!(
                started.elapsed() < Duration::from_secs(900),
                "fleet-sim did not finish"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        fleet.wait_with_output().unwrap()
    };
    let log = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{log}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        log.contains(&format!(
            "fleet-sim: {} episodes uploaded",
            TASKS.len() * EPISODES
        )),
        "{log}"
    );
    assert!(log.contains("(duplicate)"), "{log}");
    let st = status(port).unwrap();
    for i in 1..=ROBOTS {
        assert_eq!(st["robots"][format!("sim-{i}")]["episodes"], 3, "{st}");
    }

    // No more tasks: the learner ends once it has learned them, and the service with it. A
    // robot may not say so; the operator may.
    let close = |token: &str| {
        agent()
            .post(format!("http://127.0.0.1:{port}/v1/tasks/close"))
            .header("Authorization", format!("Bearer {token}"))
            .send(r#"{"end": true}"#)
            .unwrap()
            .status()
    };
    assert_eq!(close("token-1"), 403);
    assert_eq!(close(OPS), 200);
    let started = Instant::now();
    let ended = loop {
        if let Some(status) = server.try_wait().unwrap() {
            break status;
        }
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "the learner did not finish:\n{}",
            second_log.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    std::thread::sleep(Duration::from_millis(200));
    let learner_log = second_log.lock().unwrap().clone();
    assert!(ended.success(), "{learner_log}");
    if checkpointed {
        assert!(learner_log.contains("resuming from"), "{learner_log}");
    }
    let r = std::fs::read_to_string(d.join("runs/R_t_stellar_seed0.csv")).unwrap();
    assert_eq!(
        r.lines().count(),
        1 + TASKS.len(),
        "a row of R per task:\n{r}"
    );

    let root = d.join("dataset");
    let ds = LeRobotDataset::open(&root).unwrap();
    assert_eq!(ds.episodes().len(), TASKS.len() * EPISODES);
    let ledger = stellar_ingest::Ledger::load(&root).unwrap();
    let index: BTreeMap<&str, usize> = ledger
        .episodes
        .iter()
        .map(|e| (e.id.as_str(), e.episode_index))
        .collect();
    assert_eq!(index.len(), TASKS.len() * EPISODES, "ids are distinct");
    let mut instructions = Vec::new();
    let mut checked = 0;
    for robot in std::fs::read_dir(&records).unwrap() {
        for f in std::fs::read_dir(robot.unwrap().path()).unwrap() {
            let p = f.unwrap().path();
            if p.extension().is_some_and(|e| e == "json") {
                let rec: serde_json::Value =
                    serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
                let mcap = std::fs::read(p.with_extension("mcap")).unwrap();
                let id = rec["id"].as_str().unwrap();
                assert_eq!(id, sha256sum(&mcap));
                let ep = ds.read_episode(index[id]).unwrap();
                assert_eq!(ep.task.instruction, rec["instruction"].as_str().unwrap());
                let rows = |key: &str| -> Vec<Vec<f32>> {
                    serde_json::from_value(rec[key].clone()).unwrap()
                };
                let state: Vec<Vec<f32>> = ep.frames.iter().map(|f| f.state.clone()).collect();
                let action: Vec<Vec<f32>> = ep.frames.iter().map(|f| f.action.clone()).collect();
                assert_eq!(state, rows("state"), "{}", p.display());
                assert_eq!(action, rows("action"), "{}", p.display());
                instructions.push((rec["task"].as_str().unwrap().to_string(), ep.task.index));
                checked += 1;
            }
        }
    }
    assert_eq!(checked, TASKS.len() * EPISODES);
    // Task order in the dataset is the fleet's.
    for (task, index) in instructions {
        assert_eq!(TASKS[index], task);
    }
}
