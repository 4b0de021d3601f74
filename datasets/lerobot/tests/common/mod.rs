//! Shared test data: synthetic episodes with a camera, the writer config that fits them, and
//! comparisons of what the reader gives back.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use stellar_data::{Episode, Frame, Image, Task};
use stellar_lerobot::{CameraSpec, LeRobotDataset, WriterConfig};

pub const PUSH: &str = "Push the puck to a goal.";
pub const HAMMER: &str = "Hammer a screw on the wall.";
pub const FAUCET: &str = "Close a faucet.";

pub fn image(seed: usize, h: usize, w: usize) -> Result<Image> {
    let data = (0..h * w * 3)
        .map(|i| ((i * 31 + seed * 17) % 256) as u8)
        .collect();
    Ok(Image::new(h, w, 3, data)?)
}

/// An episode whose every value depends on `seed`, so episodes are told apart.
pub fn episode(seed: usize, task: &str, len: usize) -> Result<Episode> {
    let frames = (0..len)
        .map(|i| {
            Ok(Frame {
                frame_index: i,
                timestamp: i as f32 / 10.0,
                state: (0..5)
                    .map(|d| (seed * 100 + i * 10 + d) as f32 * 0.25)
                    .collect(),
                action: (0..3).map(|d| ((seed * 7 + i + d) as f32).sin()).collect(),
                images: [("front".to_string(), image(seed * 1000 + i, 8, 6)?)]
                    .into_iter()
                    .collect(),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut metadata = BTreeMap::new();
    metadata.insert("seed".to_string(), serde_json::json!(seed * 7));
    Ok(Episode {
        index: seed,
        task: Task {
            index: 0,
            instruction: task.into(),
            name: None,
        },
        frames,
        success: Some(seed.is_multiple_of(2)),
        metadata,
    })
}

pub fn config() -> WriterConfig {
    let mut c = WriterConfig::new(
        10,
        (0..5).map(|i| format!("s{i}")).collect(),
        (0..3).map(|i| format!("a{i}")).collect(),
        vec![CameraSpec {
            name: "front".into(),
            height: 8,
            width: 6,
        }],
    );
    c.robot_type = Some("test-arm".into());
    c
}

/// The first write: two tasks.
pub fn first_batch() -> Result<Vec<Episode>> {
    Ok(vec![
        episode(0, PUSH, 7)?,
        episode(1, HAMMER, 4)?,
        episode(2, PUSH, 5)?,
    ])
}

/// The append: a third task and more episodes of an existing one.
pub fn second_batch() -> Result<Vec<Episode>> {
    Ok(vec![
        episode(3, FAUCET, 6)?,
        episode(4, PUSH, 3)?,
        episode(5, FAUCET, 4)?,
    ])
}

/// Every episode of the dataset at `root`, through Stellar's reader.
pub fn read_all(root: &Path) -> Result<Vec<Episode>> {
    let ds = LeRobotDataset::open(root)?;
    if !ds.warnings().is_empty() {
        bail!("reader warnings on {}: {:?}", root.display(), ds.warnings());
    }
    Ok(ds.stream().collect::<stellar_data::Result<_>>()?)
}

/// Asserts the episodes read back are `written`, frame by frame, indexed 0.. in order.
pub fn assert_episodes(back: &[Episode], written: &[Episode]) {
    assert_eq!(back.len(), written.len(), "episode count");
    for (i, (b, w)) in back.iter().zip(written).enumerate() {
        assert_eq!(b.index, i, "episode index");
        assert_eq!(b.frames, w.frames, "episode {i} frames");
        assert_eq!(b.task.instruction, w.task.instruction, "episode {i} task");
        assert_eq!(b.success, w.success, "episode {i} success");
        assert_eq!(b.metadata, w.metadata, "episode {i} metadata");
    }
}

/// Asserts two JSON values are equal, numbers to a relative 1e-9 (absolute 1e-9 near zero).
pub fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (
                x.as_f64().unwrap_or(f64::NAN),
                y.as_f64().unwrap_or(f64::NAN),
            );
            assert!(
                (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0),
                "{at}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert_json_close(p, q, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let kx: Vec<_> = x.keys().collect();
            let ky: Vec<_> = y.keys().collect();
            assert_eq!(kx, ky, "{at}: keys");
            for (k, p) in x {
                assert_json_close(p, &y[k], &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

pub fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    Ok(serde_json::from_str(&text)?)
}

/// Every path under `root`, relative, sorted (to compare leftovers).
pub fn tree(root: &Path) -> Result<Vec<PathBuf>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        for e in std::fs::read_dir(dir)? {
            let p = e?.path();
            out.push(p.strip_prefix(root)?.to_path_buf());
            if p.is_dir() {
                walk(root, &p, out)?;
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, root, &mut out)?;
    out.sort();
    Ok(out)
}

/// The real LeRobot v3.0 sample shipped in `tests/data/lerobot_v3_sample` (its README says
/// where it came from); `$STELLAR_LEROBOT_SAMPLE` points the tests at another copy. The
/// manifest directory is read at run time: a shared target directory may run a test binary
/// built in another checkout.
pub fn sample() -> PathBuf {
    std::env::var_os("STELLAR_LEROBOT_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            std::env::var_os("CARGO_MANIFEST_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
                .join("tests/data/lerobot_v3_sample")
        })
}

/// Opens `root` without decoding videos: the sample ships without its mp4 files.
pub fn open_tabular(root: impl AsRef<Path>) -> stellar_lerobot::Result<LeRobotDataset> {
    LeRobotDataset::open_with(
        root,
        stellar_lerobot::ReadOptions {
            videos: stellar_lerobot::VideoMode::Skip,
            ..stellar_lerobot::ReadOptions::default()
        },
    )
}
