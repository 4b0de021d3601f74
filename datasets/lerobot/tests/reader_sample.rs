//! The reader on the real LeRobot v3.0 sample (`tests/data/lerobot_v3_sample`, or
//! `$STELLAR_LEROBOT_SAMPLE`), checked against values pyarrow read from the same files
//! (`tests/data/sample_expected.json`, made by `python/sample_expected.py`).

mod common;
use common::{open_tabular, sample};

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use serde_json::Value;
use stellar_data::EpisodeSource;
use stellar_lerobot::{LeRobotDataset, Version};

fn expected() -> Result<Value> {
    let p = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("tests/data/sample_expected.json");
    Ok(serde_json::from_str(&std::fs::read_to_string(p)?)?)
}

/// Expected float32 values; compared exactly after rounding the JSON number to f32 (serde_json
/// may parse a decimal one f64 ulp off, which f32 rounding absorbs).
fn f32s(v: &Value) -> Vec<f32> {
    floats(v).into_iter().map(|x| x as f32).collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default()
}

#[test]
fn metadata_counts_and_tasks_match_pyarrow() -> Result<()> {
    let exp = expected()?;
    let ds = open_tabular(sample())?;
    assert_eq!(ds.version(), Version::V3);
    let spec = ds.spec();
    assert_eq!(
        spec.num_episodes as u64,
        exp["total_episodes"].as_u64().context("count")?
    );
    assert_eq!(
        spec.num_frames as u64,
        exp["total_frames"].as_u64().context("frames")?
    );
    assert_eq!(spec.fps, 30.0);
    assert_eq!(spec.robot_type.as_deref(), Some("so101_follower"));
    assert_eq!(spec.tasks.len(), 1);
    assert_eq!(
        spec.tasks[0].instruction,
        exp["tasks"][0]["task"].as_str().context("task")?
    );
    assert_eq!(
        spec.feature("observation.state").map(|f| f.shape.clone()),
        Some(vec![6])
    );
    assert_eq!(spec.cameras().count(), 2);
    let lens: Vec<usize> = ds.episodes().iter().map(|e| e.length).collect();
    let want: Vec<usize> = exp["episodes"]
        .as_array()
        .context("episodes")?
        .iter()
        .filter_map(|e| e["length"].as_u64().map(|l| l as usize))
        .collect();
    assert_eq!(lens, want);
    Ok(())
}

#[test]
fn missing_videos_are_reported_and_tabular_data_still_read() -> Result<()> {
    let ds = open_tabular(sample())?;
    let status = ds.video_status();
    assert_eq!(status.len(), 2, "{status:?}");
    assert!(status.iter().all(|v| !v.exists));
    let warnings = ds.warnings().join("\n");
    assert!(
        warnings.contains("observation.images.front") && warnings.contains("missing"),
        "{warnings}"
    );
    assert!(
        warnings.contains("videos/observation.images.top/chunk-000/file-000.mp4"),
        "{warnings}"
    );
    let ep = ds.read_episode(0)?;
    assert_eq!(ep.len(), 373);
    assert!(ep.frames[0].images.is_empty());
    // Decoding (the default) opens the dataset, and reading an episode names the missing
    // video's feature and file.
    let ds = LeRobotDataset::open(sample())?;
    assert!(
        ds.warnings()
            .join("\n")
            .contains("reading an episode that needs one fails")
    );
    let err = ds
        .read_episode(0)
        .err()
        .context("read without its videos")?;
    let msg = err.to_string();
    assert!(
        msg.contains("video feature `observation.images.")
            && msg.contains("missing")
            && msg.contains("chunk-000/file-000.mp4"),
        "{msg}"
    );
    Ok(())
}

#[test]
fn streamed_frames_match_pyarrow_values() -> Result<()> {
    let exp = expected()?;
    let stream = open_tabular(sample())?.stream();
    assert_eq!(stream.spec().num_episodes, 4);
    let mut total = 0;
    for (ep, want) in stream.zip(exp["episodes"].as_array().context("episodes")?) {
        let ep = ep?;
        total += ep.len();
        assert_eq!(
            ep.index as u64,
            want["episode_index"].as_u64().context("idx")?
        );
        assert_eq!(ep.task.index, 0);
        assert_eq!(ep.frames[0].state, f32s(&want["first_state"]));
        let last = ep.frames.last().context("frames")?;
        assert_eq!(last.action, f32s(&want["last_action"]));
        assert_eq!(
            last.timestamp,
            want["last_timestamp"].as_f64().context("ts")? as f32
        );
        for (key, get) in [
            (
                "action_sum",
                (|f: &stellar_data::Frame| f.action.clone())
                    as fn(&stellar_data::Frame) -> Vec<f32>,
            ),
            ("state_sum", |f: &stellar_data::Frame| f.state.clone()),
        ] {
            let mut sum = [0.0f64; 6];
            for f in &ep.frames {
                for (s, v) in sum.iter_mut().zip(get(f)) {
                    *s += f64::from(v);
                }
            }
            for (a, b) in sum.iter().zip(floats(&want[key])) {
                if (a - b).abs() > 1e-6 * b.abs().max(1.0) {
                    bail!("episode {} {key}: {a} vs pyarrow {b}", ep.index);
                }
            }
        }
        for (i, f) in ep.frames.iter().enumerate() {
            assert_eq!(f.frame_index, i);
        }
    }
    assert_eq!(total, 1492);
    Ok(())
}

#[test]
fn random_access_equals_streaming() -> Result<()> {
    let ds = open_tabular(sample())?;
    let third = ds.read_episode(2)?;
    let streamed = open_tabular(sample())?
        .stream()
        .nth(2)
        .context("episode 2")??;
    assert_eq!(third, streamed);
    Ok(())
}
