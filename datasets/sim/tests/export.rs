//! Demonstration export of two short tasks end to end: export with images, read back with the
//! LeRobot reader, check the schema from Python, and replay every demo to success.

mod common;

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};
use stellar_data::{Environment, ResetRequest};
use stellar_lerobot::LeRobotDataset;
use stellar_sim::{EXPORT_REPORT_PATH, ExportConfig, ExportEvent, SimClient, export_demos};

#[test]
fn two_tasks_export_read_back_and_replay_to_success() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("demos");
    let mut cfg = ExportConfig::cw10(&out, 2);
    cfg.tasks = vec!["push-v3".into(), "window-close-v3".into()];
    cfg.sim = common::metaworld(true)?;
    cfg.seed = 100;
    let mut attempts = 0;
    let report = export_demos(&cfg, &mut |e| {
        if let ExportEvent::Attempt { .. } = e {
            attempts += 1;
        }
    })?;
    assert_eq!(report.tasks.len(), 2);
    for t in &report.tasks {
        assert_eq!(t.episodes, 2, "{t:?}");
        assert!(t.success_rate() > 0.0 && t.success_rate() <= 1.0);
    }
    assert_eq!(
        attempts,
        report.tasks.iter().map(|t| t.attempts).sum::<usize>()
    );
    assert_eq!(report.tasks[0].instruction, "Push the puck to a goal.");
    assert_eq!(report.tasks[1].instruction, "Push and close a window.");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(EXPORT_REPORT_PATH))?)?;
    assert_eq!(saved["tasks"][1]["task"], "window-close-v3");

    // Read back with the Rust reader.
    let ds = LeRobotDataset::open(&out)?;
    assert_eq!(ds.spec().num_episodes, 4);
    assert_eq!(ds.spec().num_frames, report.summary.frames);
    assert_eq!(ds.spec().fps, 80.0);
    let tasks: Vec<&str> = ds
        .spec()
        .tasks
        .iter()
        .map(|t| t.instruction.as_str())
        .collect();
    assert_eq!(
        tasks,
        ["Push the puck to a goal.", "Push and close a window."]
    );
    let cams: Vec<(&str, Vec<usize>)> = ds
        .spec()
        .cameras()
        .map(|f| (f.key.as_str(), f.shape.clone()))
        .collect();
    assert_eq!(
        cams,
        [
            ("observation.images.behindGripper", vec![64, 64, 3]),
            ("observation.images.corner2", vec![64, 64, 3])
        ]
    );

    // Python reads it against LeRobot's documented schema.
    let py = cfg.sim.python.clone();
    let script = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("../lerobot/python/check_v3.py");
    let o = Command::new(&py).arg(script).arg(&out).output()?;
    if !o.status.success() {
        bail!(
            "check_v3.py: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }

    // Replay: reset to each episode's recorded configuration, check the first observation
    // (state and both images) and run the recorded actions to success.
    let mut env = SimClient::spawn(&cfg.sim)?;
    for ep in ds.stream() {
        let ep = ep?;
        let task = ep.metadata["task_name"]
            .as_str()
            .context("task_name")?
            .to_string();
        let start = env.reset(&ResetRequest::with_config(
            task.clone(),
            ep.metadata["config"].clone(),
        ))?;
        assert_eq!(
            start.observation.state, ep.frames[0].state,
            "{task} episode {}",
            ep.index
        );
        assert_eq!(
            start.observation.images, ep.frames[0].images,
            "{task} episode {}",
            ep.index
        );
        assert_eq!(ep.success, Some(true));
        let actions: Vec<Vec<f32>> = ep.frames.iter().map(|f| f.action.clone()).collect();
        let out = env.step_chunk(&actions)?;
        assert!(
            out.success,
            "{task} episode {} replay did not succeed",
            ep.index
        );
        assert_eq!(
            out.executed,
            actions.len(),
            "success reached at a different step"
        );
    }
    env.close()?;
    Ok(())
}
