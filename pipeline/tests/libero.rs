//! `stellar run` on a LIBERO-layout dataset, evaluated closed loop in LIBERO: a tiny LeRobot
//! dataset (cameras as AV1 video, as LeRobot writes them) of seeded rollouts recorded with the
//! LIBERO backend (LIBERO has no scripted expert,
//! and its demonstrations cannot be downloaded here), laid out as LeRobot's LIBERO datasets are
//! (`observation.state` 8-d, cameras `image` and `wrist_image`, tasks by instruction only);
//! `--eval auto` must pick the LIBERO backend, whose environment (`scripts/libero-env.sh`)
//! the run finds through `STELLAR_LIBERO_PYTHON`. And a folder of LIBERO HDF5 files (LIBERO's
//! layout, written with h5py from rollouts in the simulator by
//! `datasets/sim/python/record_libero_hdf5.py`) trains the same way, its import agreeing with
//! the simulator on the state, the camera names and their orientation.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use stellar_data::{Environment, Episode, Frame, ResetRequest};
use stellar_lerobot::{CameraSpec, EncoderSettings, LeRobotDataset, LeRobotWriter, WriterConfig};
use stellar_report::{Measure, read_csv};
use stellar_sim::{SimClient, SimConfig};

const CONFIG: &str = r#"
preset = "cpu-small"
[train]
steps_per_task = 6
batch_size = 8
n_dp = 3
n_max = 6
k_know = 32
torch_threads = 1
[eval]
episodes_per_task = 1
max_steps = 8
"#;

const TASKS: [&str; 2] = [
    "open the middle drawer of the cabinet",
    "put the bowl on the plate",
];

fn libero_python() -> PathBuf {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/libero-env.sh");
    let out = Command::new("bash").arg(&script).output().unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// `episodes` seeded rollouts of each task (a hand moving in a small seeded pattern), written
/// as a LeRobot v3.0 dataset at 64x64 with the cameras as AV1 video, as LeRobot's LIBERO
/// datasets store them.
fn record(python: &Path, root: &Path, episodes: usize) {
    let mut cfg = SimConfig::libero();
    cfg.python = python.to_path_buf();
    cfg.image_size = [64, 64];
    let mut env = SimClient::spawn(&cfg).unwrap();
    let names = |p: &str, n: usize| (0..n).map(|i| format!("{p}_{i}")).collect::<Vec<_>>();
    let cameras = ["image", "wrist_image"]
        .map(|c| CameraSpec {
            name: c.into(),
            height: 64,
            width: 64,
        })
        .to_vec();
    let mut wcfg = WriterConfig::new(20, names("state", 8), names("action", 7), cameras)
        .with_video(Some(EncoderSettings::lerobot()));
    wcfg.robot_type = Some("panda".into());
    let mut writer = LeRobotWriter::create(root, wcfg).unwrap();
    for (k, task) in TASKS.iter().enumerate() {
        for e in 0..episodes {
            let seed = (10 * k + e) as u64;
            let start = env.reset(&ResetRequest::seeded(*task, seed)).unwrap();
            let mut obs = start.observation;
            let mut frames = Vec::new();
            for t in 0..12 {
                let phase = (t as f32 + seed as f32) * 0.5;
                let action = vec![
                    0.3 * phase.sin(),
                    0.3 * phase.cos(),
                    -0.2,
                    0.0,
                    0.0,
                    0.0,
                    -1.0,
                ];
                let next = env.step(&action).unwrap();
                frames.push(Frame {
                    frame_index: t,
                    timestamp: t as f32 / 20.0,
                    state: obs.state,
                    action,
                    images: obs.images,
                });
                obs = next.observation;
            }
            let mut metadata = BTreeMap::new();
            metadata.insert("config".into(), start.config.clone());
            // What LeRobot's LIBERO datasets hold: the instruction, no backend name.
            let mut task = start.task.clone();
            task.name = None;
            writer
                .add_episode(&Episode {
                    index: 0,
                    task,
                    frames,
                    success: Some(false),
                    metadata,
                })
                .unwrap();
        }
    }
    writer.finish().unwrap();
    env.shutdown().unwrap();
}

/// `stellar run --eval auto` on `data` with the tiny config, LIBERO's python given.
fn run(python: &Path, data: &Path, config: &Path, out: &Path) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .current_dir(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".."))
        .env("STELLAR_LIBERO_PYTHON", python)
        .args(["run", "--dataset"])
        .arg(data)
        .arg("--config")
        .arg(config)
        .args([
            "--variants",
            "er",
            "--seeds",
            "0",
            "--rerun",
            "none",
            "--eval",
            "auto",
        ])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.success(), log)
}

/// R of the run in `out`: a success rate for each learned (stage, task), two tasks.
fn assert_libero_report(out: &Path, log: &str) {
    assert!(
        log.contains("evaluation: sim") && log.contains("in libero"),
        "{log}"
    );
    let r = read_csv(&out.join("R_er_seed0.csv")).unwrap();
    assert_eq!(r.measure(), Measure::SuccessRate);
    assert_eq!(r.stages(), 2);
    assert_eq!(r.tasks().len(), 2);
    for (i, j) in [(0, 0), (1, 0), (1, 1)] {
        let v = r.get(i, j).unwrap();
        assert!((0.0..=1.0).contains(&v), "R[{i}][{j}] = {v}");
    }
}

#[test]
fn stellar_run_on_a_libero_dataset_with_av1_cameras_evaluates_closed_loop_in_libero() {
    let python = libero_python();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let t = Instant::now();
    record(&python, &data, 2);
    let recorded = t.elapsed();
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(data.join("meta/info.json")).unwrap()).unwrap();
    for cam in ["image", "wrist_image"] {
        let f = &info["features"][format!("observation.images.{cam}")];
        assert_eq!(f["dtype"], "video", "{f}");
        assert_eq!(f["info"]["video.codec"], "av1", "{f}");
    }
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let out = dir.path().join("out");
    let t = Instant::now();
    let (ok, log) = run(&python, &data, &config, &out);
    eprintln!(
        "recorded 4 LIBERO episodes in {recorded:.1?}; stellar run (2 tasks, 1 rollout of 8 \
         steps per seen task) in {:.1?}",
        t.elapsed()
    );
    assert!(ok, "{log}");
    assert_libero_report(&out, &log);
}

#[test]
fn a_libero_hdf5_folder_trains_closed_loop_and_its_import_matches_the_simulator() {
    let python = libero_python();
    let dir = tempfile::tempdir().unwrap();
    let h5 = dir.path().join("libero_goal");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets/sim/python/record_libero_hdf5.py");
    let t = Instant::now();
    let rec = Command::new(&python)
        .arg(&script)
        .arg(&h5)
        .args([
            "--task", TASKS[0], "--task", TASKS[1], "--demos", "2", "--steps", "10",
        ])
        .args(["--size", "64"])
        .env(
            "MUJOCO_GL",
            std::env::var("MUJOCO_GL").unwrap_or("egl".into()),
        )
        .output()
        .unwrap();
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let recorded = t.elapsed();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let out = dir.path().join("out");
    let t = Instant::now();
    let (ok, log) = run(&python, &h5, &config, &out);
    eprintln!(
        "recorded 2 LIBERO HDF5 files in {recorded:.1?}; stellar run (import, 2 tasks, \
         1 rollout of 8 steps per seen task) in {:.1?}",
        t.elapsed()
    );
    assert!(ok, "{log}");
    assert_libero_report(&out, &log);

    // The imported first frame of demo 0 is the simulator's reset to init state 0: the same
    // 8 state values and the same upright pixels under the same camera names.
    let ds = LeRobotDataset::open(out.join("imported").join("libero_goal")).unwrap();
    let ep = ds.read_episode(0).unwrap();
    let mut cfg = SimConfig::libero();
    cfg.python = python;
    cfg.image_size = [64, 64];
    let mut env = SimClient::spawn(&cfg).unwrap();
    let start = env
        .reset(&ResetRequest::with_config(
            ep.task.instruction.clone(),
            serde_json::json!({"init_state": 0}),
        ))
        .unwrap();
    let first = &ep.frames[0];
    assert_eq!(first.state, start.observation.state);
    assert_eq!(
        first.images.keys().collect::<Vec<_>>(),
        start.observation.images.keys().collect::<Vec<_>>()
    );
    for (cam, img) in &start.observation.images {
        assert!(first.images[cam] == *img, "camera {cam} differs");
    }
    env.shutdown().unwrap();
}
