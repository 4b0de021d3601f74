//! Appends batched into bounded data files: a fleet uploading without pause fills data files up
//! to the size limit (1 MiB here, so that 200 uploads of 100 frames show it; LeRobot's 100 MiB
//! is the default) instead of leaving one file per upload; the ingest ledger is one log
//! appended at each commit, never rewritten; the dataset holds every upload, value for value
//! (Stellar's reader), and LeRobot's own loader reads it (`lerobot==0.4.4`, the harness of
//! `datasets/lerobot/tests/loader`). `examples/bench_ingest.rs` does the same with 10,000
//! uploads and the default limit.
#![allow(clippy::unwrap_used)]

mod common;
#[path = "../../lerobot/tests/loader/mod.rs"]
mod loader;

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use common::{call, config, start, wait_appended};
use stellar_ingest::{CommitPolicy, HttpLimits, LEDGER_FILE, Ledger};

const UPLOADS: u64 = 200;
const FRAMES: u64 = 100;
const JOINTS: usize = 16;

/// Upload `u`'s value of joint `j` at step `k`: state and command, told apart by upload.
fn value(u: u64, k: u64, j: usize) -> (f64, f64) {
    let x = (u * 1000 + k) as f64 * 0.001 + j as f64;
    (x.sin(), (1.7 * x).cos())
}

fn data_files(root: &Path) -> Vec<(PathBuf, u64)> {
    let mut out = Vec::new();
    for chunk in std::fs::read_dir(root.join("data")).unwrap() {
        for f in std::fs::read_dir(chunk.unwrap().path()).unwrap() {
            let p = f.unwrap().path();
            let len = p.metadata().unwrap().len();
            out.push((p, len));
        }
    }
    out.sort();
    out
}

#[test]
fn a_fleet_uploading_without_pause_fills_bounded_files_and_lerobot_reads_them() {
    let py = loader::lerobot_python().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(
        dir.path(),
        HttpLimits {
            robot_upload_burst: 10_000,
            ..HttpLimits::default()
        },
    );
    // An idle time no upload gap on a busy machine reaches: the batches end at the size limit.
    cfg.commit = CommitPolicy {
        data_file_mb: 1,
        idle: Duration::from_secs(5),
        max_delay: Duration::from_secs(120),
    };
    let root = cfg.dataset.clone();
    let server = start(cfg);
    let names: Vec<String> = (0..JOINTS).map(|j| format!("j{j}")).collect();
    let task = |u: u64| {
        if u % 2 == 0 {
            "Open the drawer."
        } else {
            "Fold the towel."
        }
    };
    // Two robots, one after the other's upload, as fast as the service answers.
    let mut ids = Vec::new();
    let mut ledger_inode = None;
    for u in 0..UPLOADS {
        let rec = common::recording_of(task(u), &names, FRAMES, |k, j| value(u, k, j), &[]);
        let token = if u % 2 == 0 { "tok-1" } else { "tok-2" };
        let (code, body) = call("POST", &server.url("/v1/episodes"), Some(token), Some(&rec));
        assert_eq!(code, 201, "upload {u}: {body}");
        ids.push(body["id"].as_str().unwrap().to_string());
        let ledger = root.join("meta").join(LEDGER_FILE);
        if ledger_inode.is_none()
            && let Ok(m) = ledger.metadata()
        {
            ledger_inode = Some(m.ino());
        }
    }
    let last = ids.last().unwrap();
    assert_eq!(wait_appended(&server, last), UPLOADS as usize - 1);
    for id in &ids {
        wait_appended(&server, id);
    }
    drop(server);

    // Bounded files: every data file but the last is full (past 1 MiB, by at most about an
    // episode), and there are no more than the bytes need.
    let files = data_files(&root);
    let total: u64 = files.iter().map(|f| f.1).sum();
    let limit = 1u64 << 20;
    assert!(files.len() >= 2, "{files:?}");
    assert!(files.len() as u64 <= total / limit + 1, "{files:?}");
    for (p, len) in &files[..files.len() - 1] {
        assert!(
            *len >= limit && *len < limit + limit / 8,
            "{}: {len} bytes",
            p.display()
        );
    }
    let episode_files = std::fs::read_dir(root.join("meta/episodes/chunk-000"))
        .unwrap()
        .count();
    assert!(
        episode_files <= files.len(),
        "{episode_files} episode files"
    );

    // The ledger: one line per upload, in episode order, in the file the first commit made.
    let ledger = Ledger::load(&root).unwrap();
    assert_eq!(
        ledger
            .episodes
            .iter()
            .map(|e| e.id.clone())
            .collect::<Vec<_>>(),
        ids
    );
    let path = root.join("meta").join(LEDGER_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().count(), UPLOADS as usize);
    assert_eq!(
        Some(path.metadata().unwrap().ino()),
        ledger_inode,
        "the ledger was rewritten, not appended"
    );

    // Every upload, value for value, through Stellar's reader.
    let ds = stellar_lerobot::LeRobotDataset::open(&root).unwrap();
    assert_eq!(ds.episodes().len(), UPLOADS as usize);
    for u in 0..UPLOADS {
        let ep = ds.read_episode(u as usize).unwrap();
        assert_eq!(ep.task.instruction, task(u));
        assert_eq!(ep.frames.len(), FRAMES as usize);
        for (k, f) in ep.frames.iter().enumerate() {
            for j in 0..JOINTS {
                let (s, a) = value(u, k as u64, j);
                assert_eq!(f.state[j], s as f32, "upload {u} frame {k} joint {j}");
                assert_eq!(f.action[j], a as f32, "upload {u} frame {k} joint {j}");
            }
        }
    }

    // LeRobot's loader reads the same, every frame where LeRobot puts it.
    let view = loader::lerobot_view(&py, &root).unwrap();
    assert_eq!(view["num_episodes"], UPLOADS, "{view}");
    assert_eq!(view["num_frames"], UPLOADS * FRAMES);
    assert_eq!(
        view["tasks"],
        serde_json::json!(["Open the drawer.", "Fold the towel."])
    );
    let episodes = view["episodes"].as_array().unwrap();
    for (u, e) in episodes.iter().enumerate() {
        assert_eq!(e["indices_ok"], true, "episode {u}");
        assert_eq!(e["length"], FRAMES);
        assert_eq!(e["tasks"], serde_json::json!([task(u as u64)]));
        let first: Vec<f32> = e["first_state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let want: Vec<f32> = (0..JOINTS)
            .map(|j| value(u as u64, 0, j).0 as f32)
            .collect();
        assert_eq!(first, want, "episode {u}");
    }
}
