#![allow(clippy::unwrap_used)]
//! Deploy-log round trips on the built-in G1: sink -> MCAP file -> stellar-mcap reader gives
//! the (clamped) commands back; the file decodes with the reference Python implementation
//! (`mcap` + `mcap-ros2-support`); a truncated log is a clear error naming the file.

use std::path::{Path, PathBuf};
use std::process::Command;

use stellar_mcap::{Error as McapError, read_recording};
use stellar_robot::{Embodiment, McapLog, RobotSink};

mod common;
use common::{recording_layout, task_metadata};

const STEPS: usize = 40;
const INSTRUCTION: &str = "Put the cup on the tray.";

/// Row `k` asks every dimension for `0.05 k`: below every per-step speed limit (arms 3.14/30,
/// grippers 2/30 per step), so the only change the safety layer makes is the clamp at each
/// joint's upper limit (1.48 for the elbow joints, 1.0 for the grippers, ...).
fn chunk_rows() -> Vec<Vec<f32>> {
    (0..STEPS).map(|k| vec![0.05f32 * k as f32; 16]).collect()
}

fn expected(g1: &Embodiment) -> Vec<Vec<f64>> {
    let uppers: Vec<f64> = g1.joints().map(|j| j.upper).collect();
    chunk_rows()
        .iter()
        .map(|row| {
            row.iter()
                .zip(&uppers)
                .map(|(&v, &u)| f64::from(v).min(u))
                .collect()
        })
        .collect()
}

/// Writes the 40 steps (two chunks of 20) with the task instruction as metadata.
fn write_log(path: &Path) -> Embodiment {
    let g1 = Embodiment::agibot_g1();
    let mut log = McapLog::create(path).unwrap();
    log.write_metadata("task", task_metadata(INSTRUCTION))
        .unwrap();
    let mut sink = RobotSink::new(g1.clone(), log).unwrap();
    let rows = chunk_rows();
    let a = sink.send_chunk(&rows[..20]).unwrap();
    let b = sink.send_chunk(&rows[20..]).unwrap();
    assert_eq!(a.steps + b.steps, STEPS);
    assert_eq!(a.rate_limited + b.rate_limited, 0);
    // Clamped joint-steps: every row value above its joint's upper limit (the 1.48 joints
    // from k = 30, the 1.74 wrists from k = 35, the grippers from k = 21).
    let uppers: Vec<f64> = g1.joints().map(|j| j.upper).collect();
    let want: usize = (0..STEPS)
        .map(|k| {
            uppers
                .iter()
                .filter(|&&u| f64::from(0.05f32 * k as f32) > u)
                .count()
        })
        .sum();
    assert_eq!(a.clamped + b.clamped, want);
    assert!(want > 0);
    sink.finish().unwrap();
    g1
}

#[test]
fn sink_to_mcap_to_reader_gives_back_the_clamped_commands() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = write_log(&path);
    let rec = read_recording(&path, &recording_layout(&g1, g1.command_topics())).unwrap();
    assert_eq!(rec.instruction, INSTRUCTION);
    let names: Vec<String> = g1.joints().map(|j| j.name.clone()).collect();
    assert_eq!(rec.action_names, names);
    assert_eq!(rec.frames.len(), STEPS);
    let want = expected(&g1);
    for (k, frame) in rec.frames.iter().enumerate() {
        let w: Vec<f32> = want[k].iter().map(|&v| v as f32).collect();
        assert_eq!(frame.action, w, "step {k}");
        assert_eq!(frame.state, w, "step {k}");
        assert!((f64::from(frame.timestamp) - k as f64 / 30.0).abs() < 1e-6);
    }
    // Spot values: left elbow (idx24) stops at its 1.48 limit, grippers at 1.0.
    assert_eq!(rec.frames[39].action[3], 1.48);
    assert_eq!(rec.frames[39].action[14], 1.0);
    assert_eq!(rec.frames[10].action[0], 0.5);
}

/// The venv's Python (where bootstrap installs `mcap` and `mcap-ros2-support`), else python3.
fn python() -> PathBuf {
    match std::env::var_os("STELLAR_VENV") {
        Some(venv) => PathBuf::from(venv).join("bin/python"),
        None => PathBuf::from("python3"),
    }
}

#[test]
fn reference_python_decoder_reads_the_same_joint_states() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = write_log(&path);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/decode_joint_states.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "decode_joint_states.py failed (is the venv bootstrapped with mcap and mcap-ros2-support? scripts/bootstrap.sh): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["profile"], "ros2");
    assert_eq!(json["metadata"]["task"]["instruction"], INSTRUCTION);
    let mut messages = json["messages"].as_array().unwrap().clone();
    // Readers order by log time; ties (one step's three topics) by the writer's sequence.
    messages.sort_by_key(|m| (m["log_time"].as_u64(), m["sequence"].as_u64()));
    assert_eq!(messages.len(), STEPS * g1.groups.len());
    let want = expected(&g1);
    let period = g1.period_ns();
    for (i, m) in messages.iter().enumerate() {
        let (k, g) = (i / g1.groups.len(), i % g1.groups.len());
        let group = &g1.groups[g];
        assert_eq!(m["topic"], group.topic.as_str(), "message {i}");
        assert_eq!(m["schema"], "sensor_msgs/msg/JointState");
        assert_eq!(m["schema_encoding"], "ros2msg");
        assert_eq!(m["message_encoding"], "cdr");
        let t = k as u64 * period;
        assert_eq!(m["log_time"].as_u64(), Some(t), "message {i}");
        assert_eq!(m["stamp_ns"].as_u64(), Some(t), "message {i}");
        assert_eq!(m["sequence"].as_u64(), Some(i as u64));
        let names: Vec<&str> = m["name"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        let want_names: Vec<&str> = group.joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, want_names);
        let offset: usize = g1.groups[..g].iter().map(|gr| gr.joints.len()).sum();
        let pos: Vec<f64> = m["position"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(pos.len(), group.joints.len());
        for (j, p) in pos.iter().enumerate() {
            assert!(
                (p - want[k][offset + j]).abs() < 1e-12,
                "message {i} joint {j}: {p}"
            );
        }
        assert!(m["velocity"].as_array().unwrap().is_empty());
        assert!(m["effort"].as_array().unwrap().is_empty());
    }
}

#[test]
fn truncated_deploy_log_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = write_log(&path);
    let bytes = std::fs::read(&path).unwrap();
    for cut in [bytes.len() - 5, bytes.len() / 2, 10] {
        let short = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&short, &bytes[..cut]).unwrap();
        let err = read_recording(&short, &recording_layout(&g1, g1.command_topics())).unwrap_err();
        assert!(matches!(err, McapError::Mcap { .. }), "cut at {cut}: {err}");
        assert!(err.to_string().contains(&format!("cut{cut}.mcap")), "{err}");
    }
}
