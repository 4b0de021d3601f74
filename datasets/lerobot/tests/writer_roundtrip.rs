//! Writer round trip (Rust reader) and Python-side compatibility (pyarrow against LeRobot's
//! documented v3 schema, `python/check_v3.py`, run with `$STELLAR_VENV/bin/python`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use stellar_data::{Episode, Frame, Image, Task};
use stellar_lerobot::{CameraSpec, LeRobotDataset, LeRobotWriter, WriterConfig};

fn venv_python() -> Result<PathBuf> {
    let Some(v) = std::env::var_os("STELLAR_VENV") else {
        bail!("STELLAR_VENV is not set: run scripts/bootstrap.sh, then `source scripts/env.sh`");
    };
    let p = PathBuf::from(v).join("bin/python");
    if !p.exists() {
        bail!("{} missing: run scripts/bootstrap.sh", p.display());
    }
    Ok(p)
}

fn image(seed: usize, h: usize, w: usize) -> Result<Image> {
    let data = (0..h * w * 3)
        .map(|i| ((i * 31 + seed * 17) % 256) as u8)
        .collect();
    Ok(Image::new(h, w, 3, data)?)
}

fn episode(index: usize, task: &str, len: usize) -> Result<Episode> {
    let frames = (0..len)
        .map(|i| {
            Ok(Frame {
                frame_index: i,
                timestamp: i as f32 / 10.0,
                state: (0..5)
                    .map(|d| (index * 100 + i * 10 + d) as f32 * 0.25)
                    .collect(),
                action: (0..3).map(|d| ((i + d) as f32).sin()).collect(),
                images: [("front".to_string(), image(index * 1000 + i, 8, 6)?)]
                    .into_iter()
                    .collect(),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut metadata = BTreeMap::new();
    metadata.insert("seed".to_string(), serde_json::json!(index * 7));
    Ok(Episode {
        index,
        task: Task {
            index: 0,
            instruction: task.into(),
            name: None,
        },
        frames,
        success: Some(index.is_multiple_of(2)),
        metadata,
    })
}

fn config(file_mb: usize) -> WriterConfig {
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
    c.data_file_size_mb = file_mb;
    c
}

fn write(root: &Path, eps: &[Episode], file_mb: usize) -> Result<()> {
    let mut w = LeRobotWriter::create(root, config(file_mb))?;
    for e in eps {
        w.add_episode(e)?;
    }
    let s = w.finish()?;
    assert_eq!(s.episodes, eps.len());
    assert_eq!(s.frames, eps.iter().map(Episode::len).sum::<usize>());
    Ok(())
}

fn episodes() -> Result<Vec<Episode>> {
    Ok(vec![
        episode(0, "Push the puck to a goal.", 7)?,
        episode(1, "Hammer a screw on the wall.", 4)?,
        episode(2, "Push the puck to a goal.", 5)?,
    ])
}

#[test]
fn round_trip_through_the_reader() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let eps = episodes()?;
    // A zero size limit closes the data file after every episode: three files.
    write(dir.path(), &eps, 0)?;
    assert!(dir.path().join("data/chunk-000/file-002.parquet").exists());
    let ds = LeRobotDataset::open(dir.path())?;
    assert!(ds.warnings().is_empty(), "{:?}", ds.warnings());
    assert_eq!(ds.spec().tasks.len(), 2);
    let back: Vec<Episode> = ds.stream().collect::<stellar_data::Result<_>>()?;
    assert_eq!(back.len(), 3);
    for (a, b) in eps.iter().zip(&back) {
        assert_eq!(a.frames, b.frames, "episode {}", a.index);
        assert_eq!(a.task.instruction, b.task.instruction);
        assert_eq!(a.success, b.success);
        assert_eq!(a.metadata, b.metadata);
    }
    assert_eq!(back[1].task.index, 1);
    assert_eq!(back[2].task.index, 0);
    Ok(())
}

#[test]
fn python_reads_the_documented_v3_schema() -> Result<()> {
    let py = venv_python()?;
    let dir = tempfile::tempdir()?;
    let eps = episodes()?;
    write(dir.path(), &eps, 100)?;
    let script = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("python/check_v3.py");
    let out = Command::new(&py).arg(script).arg(dir.path()).output()?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        bail!(
            "check_v3.py failed: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let r: serde_json::Value = serde_json::from_str(&stdout).context("check_v3.py output")?;
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["episodes"], 3);
    assert_eq!(r["frames"], 16);
    assert_eq!(
        r["tasks"],
        serde_json::json!(["Push the puck to a goal.", "Hammer a screw on the wall."])
    );
    let first: Vec<f32> = r["first_action"]
        .as_array()
        .context("first_action")?
        .iter()
        .filter_map(|v| v.as_f64().map(|x| x as f32))
        .collect();
    assert_eq!(first, eps[0].frames[0].action);
    // Column sums and the mean in stats.json agree with the values written.
    let mut sum = [0.0f64; 3];
    for e in &eps {
        for f in &e.frames {
            for (s, a) in sum.iter_mut().zip(&f.action) {
                *s += f64::from(*a);
            }
        }
    }
    for d in 0..3 {
        let py_sum = r["action_sum"][d].as_f64().context("sum")?;
        let py_mean = r["action_mean_stats"][d].as_f64().context("mean")?;
        assert!((py_sum - sum[d]).abs() < 1e-9, "{py_sum} vs {}", sum[d]);
        assert!((py_mean - sum[d] / 16.0).abs() < 1e-9, "{py_mean}");
    }
    let px = &r["images"]["observation.images.front"]["first_pixel"];
    let img = &eps[0].frames[0].images["front"];
    assert_eq!(
        *px,
        serde_json::json!([img.data()[0], img.data()[1], img.data()[2]])
    );
    Ok(())
}

#[test]
fn nan_action_is_rejected_naming_episode_frame_and_field() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut w = LeRobotWriter::create(dir.path(), config(100))?;
    let mut e = episode(4, "x", 3)?;
    e.frames[2].action[1] = f32::NAN;
    let err = w
        .add_episode(&e)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("episode 4 frame 2 action") && err.contains("NaN"),
        "{err}"
    );
    Ok(())
}

#[test]
fn wrong_camera_shape_is_rejected() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut w = LeRobotWriter::create(dir.path(), config(100))?;
    let mut e = episode(0, "x", 2)?;
    for f in &mut e.frames {
        f.images.insert("front".into(), image(0, 4, 4)?);
    }
    let err = w
        .add_episode(&e)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("cameras") && err.contains("front"), "{err}");
    Ok(())
}

#[test]
fn non_empty_output_folder_is_refused() -> Result<()> {
    let dir = tempfile::tempdir()?;
    std::fs::write(dir.path().join("keep.txt"), "x")?;
    let err = LeRobotWriter::create(dir.path(), config(100))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("not empty"), "{err}");
    Ok(())
}
