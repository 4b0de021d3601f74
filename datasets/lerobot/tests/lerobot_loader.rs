//! LeRobot's own loader (`lerobot==0.4.4`, in the environment `scripts/lerobot-env.sh`
//! creates) reads what the writer wrote and appended, frame by frame, and reads the state a
//! kill right before an append's commit point leaves as the dataset before the append; and it
//! reads a dataset whose cameras the writer stored as AV1 video, the same frames Stellar's
//! reader decodes. Without that environment the tests fail, saying why.

mod common;
mod loader;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Result;
use common::*;
use serde_json::Value;
use stellar_data::{CRASH_ENV, Episode, Frame, Task};
use stellar_lerobot::{CameraSpec, EncoderSettings, LeRobotDataset, LeRobotWriter, WriterConfig};
use stellar_video::pattern::pattern;

/// The python of the LeRobot environment, created on first use.
fn lerobot_python() -> Result<PathBuf> {
    loader::lerobot_python().map_err(anyhow::Error::msg)
}

/// What LeRobot's loader reports for the dataset at `root` (`python/check_lerobot.py`).
fn lerobot_view(py: &Path, root: &Path) -> Result<Value> {
    loader::lerobot_view(py, root).map_err(anyhow::Error::msg)
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_f64().map(|x| x as f32))
                .collect()
        })
        .unwrap_or_default()
}

/// Asserts LeRobot's view is exactly the episodes `eps` with task table `tasks`.
fn assert_view(view: &Value, eps: &[Episode], tasks: &[&str]) {
    let frames: usize = eps.iter().map(Episode::len).sum();
    assert_eq!(view["num_episodes"], eps.len(), "{view}");
    assert_eq!(view["num_frames"], frames);
    assert_eq!(view["total_tasks"], tasks.len());
    assert_eq!(view["tasks"], serde_json::json!(tasks));
    let got = view["episodes"].as_array().cloned().unwrap_or_default();
    assert_eq!(got.len(), eps.len());
    for (i, (g, e)) in got.iter().zip(eps).enumerate() {
        assert_eq!(g["episode_index"], i);
        assert_eq!(g["length"], e.len(), "episode {i}");
        assert_eq!(
            g["tasks"],
            serde_json::json!([e.task.instruction]),
            "episode {i}"
        );
        assert_eq!(g["indices_ok"], true, "episode {i}");
        assert_eq!(floats(&g["first_state"]), e.frames[0].state, "episode {i}");
        assert_eq!(
            floats(&g["last_action"]),
            e.frames[e.len() - 1].action,
            "episode {i}"
        );
        let img = e.frames[0].images["front"].data();
        assert_eq!(
            g["first_pixel"]["observation.images.front"],
            serde_json::json!([img[0], img[1], img[2]]),
            "episode {i}"
        );
    }
    // stats.json as LeRobot parsed it: the action mean over every frame.
    let mut sum = [0.0f64; 3];
    for f in eps.iter().flat_map(|e| &e.frames) {
        for (s, a) in sum.iter_mut().zip(&f.action) {
            *s += f64::from(*a);
        }
    }
    assert_eq!(view["action_count"], frames);
    for (d, s) in sum.iter().enumerate() {
        let m = view["action_mean"][d].as_f64().unwrap_or(f64::NAN);
        assert!((m - s / frames as f64).abs() < 1e-9, "action mean {d}: {m}");
    }
}

#[test]
fn lerobot_loads_appended_and_pre_commit_datasets() -> Result<()> {
    let py = lerobot_python()?;
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let (first, second) = (first_batch()?, second_batch()?);
    let mut w = LeRobotWriter::create(&root, config())?;
    for e in &first {
        w.add_episode(e)?;
    }
    w.finish()?;
    assert_view(&lerobot_view(&py, &root)?, &first, &[PUSH, HAMMER]);

    // A child appender aborted right before the commit point: its data files are in place
    // under data/ and its metadata is staged; LeRobot still sees the dataset before the append.
    let out = Command::new(std::env::current_exe()?)
        .args([
            "--exact",
            "lerobot_test_child_appends_when_asked",
            "--nocapture",
        ])
        .env(CHILD_ROOT, &root)
        .env(CRASH_ENV, "lerobot-before-commit")
        .output()?;
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr).contains("lerobot-before-commit"),
        "child was not aborted: {:?} {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(root.join("data/chunk-000/file-001.parquet").is_file());
    assert!(root.join("meta.stellar-next").is_dir());
    assert_view(&lerobot_view(&py, &root)?, &first, &[PUSH, HAMMER]);

    // The next append cleans up and commits; LeRobot sees every episode and the new task.
    let mut w = LeRobotWriter::append(&root, config())?;
    for e in &second {
        w.add_episode(e)?;
    }
    w.finish()?;
    let all: Vec<Episode> = first.iter().chain(&second).cloned().collect();
    assert_view(&lerobot_view(&py, &root)?, &all, &[PUSH, HAMMER, FAUCET]);
    Ok(())
}

#[test]
fn lerobot_loads_named_tasks_and_two_tasks_of_one_instruction() -> Result<()> {
    let py = lerobot_python()?;
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let named = |seed: usize, text: &str, name: Option<&str>, n: usize| -> Result<Episode> {
        let mut e = episode(seed, text, n)?;
        e.task.name = name.map(str::to_string);
        Ok(e)
    };
    let scene3 = "libero_90/KITCHEN_SCENE3_turn_on_the_stove";
    let scene9 = "libero_90/KITCHEN_SCENE9_turn_on_the_stove";
    let stove = "turn on the stove";
    let eps = vec![
        named(0, stove, Some(scene3), 4)?,
        named(1, stove, Some(scene9), 5)?,
        named(2, HAMMER, None, 3)?,
        named(3, stove, Some(scene3), 2)?,
    ];
    let mut w = LeRobotWriter::create(&root, config())?;
    for e in &eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    let view = lerobot_view(&py, &root)?;
    // LeRobot's loader reads the table with its name column and every frame with its text.
    assert_view(&view, &eps, &[stove, stove, HAMMER]);
    assert_eq!(
        view["task_names"],
        serde_json::json!([scene3, scene9, null]),
        "{view}"
    );
    Ok(())
}

/// Environment variable handing the child appender its dataset.
const CHILD_ROOT: &str = "STELLAR_TEST_LEROBOT_CHILD_ROOT";

/// The child process of [`lerobot_loads_appended_and_pre_commit_datasets`]; run without the
/// variable it has nothing to do.
#[test]
fn lerobot_test_child_appends_when_asked() -> Result<()> {
    let Some(root) = std::env::var_os(CHILD_ROOT) else {
        return Ok(());
    };
    let mut w = LeRobotWriter::append(Path::new(&root), config())?;
    for e in &second_batch()? {
        w.add_episode(e)?;
    }
    w.finish()?;
    Ok(())
}

/// The pixel (0, 0) of `img` as LeRobot's check reports it.
fn corner(img: &stellar_data::Image) -> [i64; 3] {
    let d = img.data();
    [d[0], d[1], d[2]].map(i64::from)
}

fn pixel(v: &Value) -> [i64; 3] {
    let f = floats(v);
    [0, 1, 2].map(|i| f.get(i).map_or(i64::MIN / 2, |x| *x as i64))
}

#[test]
fn lerobot_loads_a_dataset_whose_cameras_stellar_stored_as_av1() -> Result<()> {
    let py = lerobot_python()?;
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let cfg = WriterConfig::new(
        10,
        vec!["s0".into(), "s1".into()],
        vec!["a0".into(), "a1".into()],
        ["front", "wrist"]
            .map(|name| CameraSpec {
                name: name.into(),
                height: 64,
                width: 64,
            })
            .to_vec(),
    )
    .with_video(Some(EncoderSettings::lerobot()));
    let eps: Vec<Episode> = [(PUSH, 9), (HAMMER, 12), (PUSH, 7)]
        .iter()
        .enumerate()
        .map(|(e, &(task, n))| Episode {
            index: e,
            task: Task {
                index: 0,
                instruction: task.into(),
                name: None,
            },
            frames: (0..n)
                .map(|t| Frame {
                    frame_index: t,
                    timestamp: t as f32 / 10.0,
                    state: vec![e as f32, t as f32 * 0.5],
                    action: vec![(t as f32).cos(), e as f32],
                    images: [
                        ("front".to_string(), pattern(e, t, 64)),
                        ("wrist".to_string(), pattern(e + 3, t, 64)),
                    ]
                    .into_iter()
                    .collect(),
                })
                .collect(),
            success: Some(true),
            metadata: Default::default(),
        })
        .collect();
    let mut w = LeRobotWriter::create(&root, cfg)?;
    for e in &eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    let ours: Vec<Episode> = LeRobotDataset::open(&root)?
        .stream()
        .collect::<stellar_data::Result<_>>()?;
    let view = lerobot_view(&py, &root)?;
    assert_eq!(view["num_episodes"], 3, "{view}");
    assert_eq!(view["num_frames"], 28);
    assert_eq!(view["tasks"], serde_json::json!([PUSH, HAMMER]));
    let got = view["episodes"].as_array().cloned().unwrap_or_default();
    assert_eq!(got.len(), 3);
    for (e, (g, ep)) in got.iter().zip(&ours).enumerate() {
        assert_eq!(g["length"], ep.len(), "episode {e}");
        assert_eq!(g["indices_ok"], true, "episode {e}");
        assert_eq!(floats(&g["first_state"]), ep.frames[0].state, "episode {e}");
        // Each episode's first and last frame, as LeRobot's video backend decodes them from
        // the shared file at the episode's window, is the frame Stellar's reader decodes there
        // (up to the two YUV-to-RGB conversions), and not its neighbour, which Stellar's
        // decode of the pattern (checked against the source by PSNR in tests/video.rs) tells
        // apart by more than that.
        for cam in ["front", "wrist"] {
            let key = format!("observation.images.{cam}");
            for (which, t, n) in [
                ("first_pixel", 0, 1),
                ("last_pixel", ep.len() - 1, ep.len() - 2),
            ] {
                let theirs = pixel(&g[which][&key]);
                let mine = corner(&ep.frames[t].images[cam]);
                let next = corner(&ep.frames[n].images[cam]);
                let off = |a: [i64; 3], b: [i64; 3]| {
                    (0..3).map(|c| (a[c] - b[c]).abs()).max().unwrap_or(0)
                };
                assert!(
                    off(theirs, mine) <= 3 && off(theirs, next) > 3,
                    "episode {e} {cam} {which}: LeRobot {theirs:?}, Stellar {mine:?}, Stellar's frame {n} {next:?}"
                );
            }
        }
    }
    Ok(())
}
