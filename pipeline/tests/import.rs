//! `stellar run` and `stellar import` on data in other formats: HDF5 written by h5py in
//! LIBERO's and AgiBot World's layouts (`datasets/hdf5/python/write_fixtures.py`), each trained
//! on the cpu-small preset and evaluated offline (no LIBERO simulator here; AgiBot World has
//! none), the import holding the values the script wrote and a second run reusing it; and an
//! MCAP recording written by rosbags (`datasets/mcap/tests/fixtures/`).
#![allow(clippy::unwrap_used)]

use std::path::Path;

use serde_json::Value;
use stellar_data::Image;
use stellar_lerobot::LeRobotDataset;

mod common;
use common::{
    offline_matrix, repo, run_er, stellar_with as stellar, text, tiny_config, write_hdf5_fixtures,
};

/// Writes the fixtures with h5py into `dir`: LIBERO files of 4 demonstrations (128 x 128
/// cameras), an AgiBot World folder of 2 tasks x 4 episodes (three 64 x 48 H.264 cameras
/// each, written by the ffmpeg CLI); returns the values written.
fn write_fixtures(dir: &Path) -> Value {
    write_hdf5_fixtures(dir, &["--demos", "4", "--frames", "16"])
}

/// The run learned both tasks and scored them by action error on held-out episodes.
fn assert_offline_report(out: &Path, log: &str) {
    assert!(log.contains("evaluation: offline"), "{log}");
    offline_matrix(out);
    assert!(
        out.join("checkpoints/er_seed0/task_1/policy.safetensors")
            .is_file()
    );
}

#[test]
fn a_libero_hdf5_folder_trains_through_stellar_run_with_offline_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let expected = write_fixtures(dir.path());
    let config = tiny_config(dir.path());
    let data = dir.path().join("libero");
    let out = dir.path().join("out");
    let o = run_er(&data, &config, &out, "offline");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("importing"), "{log}");
    assert_offline_report(&out, &log);

    // The import: LeRobot's LIBERO names, the cameras as images, the values h5py wrote.
    let imported = out.join("imported/libero");
    let ds = LeRobotDataset::open(&imported).unwrap();
    let tasks: Vec<&str> = ds
        .spec()
        .tasks
        .iter()
        .map(|t| t.instruction.as_str())
        .collect();
    assert_eq!(
        tasks,
        vec![
            "turn on the stove and put the moka pot on it",
            "put both the alphabet soup and the tomato sauce in the basket"
        ]
    );
    assert_eq!(ds.spec().fps, 20.0);
    for cam in ["image", "wrist_image"] {
        let f = ds
            .spec()
            .feature(&format!("observation.images.{cam}"))
            .unwrap();
        assert_eq!(f.shape, vec![128, 128, 3]);
    }
    let ep = ds.read_episode(1).unwrap();
    let want = &expected["libero"][0]["episodes"][1];
    assert_eq!(ep.len(), want["frames"].as_u64().unwrap() as usize);
    for (i, f) in ep.frames.iter().enumerate() {
        let a: Vec<f32> = want["actions"][i]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(f.action, a, "frame {i}");
        let sum: u64 = f.images["wrist_image"]
            .data()
            .iter()
            .map(|&b| u64::from(b))
            .sum();
        assert_eq!(
            sum,
            want["cameras"]["wrist_image"][i]["sum"].as_u64().unwrap()
        );
    }

    // A second run with the same --out reuses the import.
    let again = run_er(&data, &config, &out, "offline");
    let log = text(&again);
    assert!(again.status.success(), "{log}");
    assert!(!log.contains("importing"), "{log}");
}

#[test]
fn an_agibot_world_folder_with_cameras_trains_through_stellar_run_and_imports_to_lerobot() {
    let dir = tempfile::tempdir().unwrap();
    let expected = write_fixtures(dir.path());
    let config = tiny_config(dir.path());
    let data = dir.path().join("agibot");
    let out = dir.path().join("out");
    // `auto` evaluates offline and says why, in the run's lines and in the report.
    let o = run_er(&data, &config, &out, "auto");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert_offline_report(&out, &log);
    let why =
        "no simulator knows 2 of the 2 tasks: `task_327` (\"Pickup items in the supermarket\")";
    assert!(log.contains(why), "{log}");
    let report = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(report.contains(why), "{report}");
    // Offline metrics are named as errors, lower is better, in the error's unit.
    assert!(report.contains("Final error (↓)"), "{report}");
    assert!(
        !report.contains("Final SR (↑)") && !report.contains("AUC (↑)"),
        "{report}"
    );
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert!(
        csv.starts_with("# measure: action_error\nmethod,seeds,error_when_learned,"),
        "{csv}"
    );
    // `sim` on tasks no simulator knows is an error listing them, before any training.
    let o = run_er(&data, &config, &dir.path().join("sim"), "sim");
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    assert!(log.contains("--eval sim") && log.contains(why), "{log}");

    // `stellar import` writes the same episodes: G1 joint names, the values h5py wrote.
    let imported = dir.path().join("agibot_lerobot");
    let o = stellar(&[
        "import",
        &data.display().to_string(),
        "--out",
        &imported.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let ds = LeRobotDataset::open(&imported).unwrap();
    assert_eq!(ds.spec().fps, 30.0);
    let names = ds.spec().feature("action").unwrap().names.clone().unwrap();
    assert_eq!(names[0], "idx21_arm_l_joint1");
    assert_eq!(names[15], "right_gripper");
    let want = expected["agibot"].as_array().unwrap();
    assert_eq!(ds.episodes().len(), want.len());
    // And with the cameras stored as H.264 video (`--video h264`): the recorded timestamps
    // jitter around i / fps, so the frames are written at i / fps.
    let as_video = dir.path().join("agibot_h264");
    let o = stellar(&[
        "import",
        &data.display().to_string(),
        "--video",
        "h264",
        "--out",
        &as_video.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let video = LeRobotDataset::open(&as_video).unwrap();
    assert_eq!(video.episodes().len(), want.len());
    for (p, w) in want.iter().enumerate() {
        let ep = ds.read_episode(p).unwrap();
        let from_video = video.read_episode(p).unwrap();
        for (f, (a, b)) in ep.frames.iter().zip(&from_video.frames).enumerate() {
            assert_eq!(a.state, b.state, "episode {p} frame {f}");
            for (camera, image) in &a.images {
                let db = stellar_video::psnr(image, &b.images[camera]);
                assert!(db >= 30.0, "episode {p} frame {f} {camera}: {db:.1} dB");
            }
        }
        assert_eq!(ep.task.instruction, w["instruction"].as_str().unwrap());
        let last = w["frames"].as_u64().unwrap() as usize - 1;
        let state: Vec<f32> = w["state"][last]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(ep.frames[last].state, state, "episode {p}");
        // The cameras: the H.264 videos the ffmpeg CLI wrote, decoded at each frame's time.
        for (stem, c) in w["cameras"].as_object().unwrap() {
            let (h, wd) = (
                c["height"].as_u64().unwrap() as usize,
                c["width"].as_u64().unwrap() as usize,
            );
            let raw = std::fs::read(c["frames"].as_str().unwrap()).unwrap();
            let picture =
                Image::new(h, wd, 3, raw[last * h * wd * 3..][..h * wd * 3].to_vec()).unwrap();
            let got = &ep.frames[last].images[stem.strip_suffix("_color").unwrap()];
            let db = stellar_video::psnr(got, &picture);
            assert!(db >= 30.0, "episode {p} {stem}: {db:.1} dB");
        }
    }
}

#[test]
fn an_mcap_recording_imports_to_lerobot_with_its_instruction_and_joints() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = repo().join("datasets/mcap/tests/fixtures");
    let want: Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures.join("rosbags_plain.json")).unwrap(),
    )
    .unwrap();
    let out = dir.path().join("fleet");
    let o = stellar(&[
        "import",
        &fixtures.join("rosbags_plain.mcap").display().to_string(),
        "--state-topic",
        "/robot/joint_states",
        "--action-topic",
        "/robot/arm_cmd,/robot/gripper_cmd",
        "--instruction-topic",
        "/task/instruction",
        "--fps",
        "50",
        "--out",
        &out.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.spec().fps, 50.0);
    assert_eq!(ds.episodes().len(), 1);
    let ep = ds.read_episode(0).unwrap();
    assert_eq!(ep.task.instruction, want["instruction"].as_str().unwrap());
    let names = ds
        .spec()
        .feature("observation.state")
        .unwrap()
        .names
        .clone()
        .unwrap();
    assert_eq!(names, vec!["shoulder", "elbow", "wrist"]);
    // The first frame's state is the first JointState message (the resampling starts there).
    let first: Vec<f32> = want["joint_topics"]["/robot/joint_states"]["messages"][0]["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(ep.frames[0].state, first);
    assert_eq!(ep.frames[0].action.len(), 4);
}

#[test]
fn a_bad_hdf5_file_fails_the_import_naming_the_file_and_path_and_leaves_no_folder() {
    let dir = tempfile::tempdir().unwrap();
    write_fixtures(dir.path());
    let bad = dir.path().join("bad/libero_missing_key.hdf5");
    let out = dir.path().join("imported");
    let o = stellar(&[
        "import",
        &bad.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    assert!(
        log.contains(&bad.display().to_string()) && log.contains("data/demo_1/obs/gripper_states"),
        "{log}"
    );
    assert!(!out.exists(), "the failed import left {}", out.display());
}

#[test]
fn libero_files_import_as_one_task_each_named_by_their_bddl_file_and_resolve_to_libero() {
    let dir = tempfile::tempdir().unwrap();
    write_fixtures(dir.path());
    // LIBERO-90's two "turn on the stove" scenes: two tasks, each with its own episodes.
    let shared = dir.path().join("shared");
    let o = stellar(&[
        "import",
        &dir.path().join("libero_90_shared").display().to_string(),
        "--out",
        &shared.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let ds = LeRobotDataset::open(&shared).unwrap();
    let tasks = ds.spec().tasks.clone();
    let names: Vec<Option<&str>> = tasks.iter().map(|t| t.name.as_deref()).collect();
    assert_eq!(
        names,
        vec![
            Some("libero_90/KITCHEN_SCENE3_turn_on_the_stove"),
            Some("libero_90/KITCHEN_SCENE9_turn_on_the_stove")
        ]
    );
    assert!(tasks.iter().all(|t| t.instruction == "turn on the stove"));
    assert_eq!(ds.episodes_of(&tasks[0]), vec![0, 1, 2]);
    assert_eq!(ds.episodes_of(&tasks[1]), vec![3, 4, 5]);
    assert_eq!(
        ds.read_episode(4).unwrap().task.name.as_deref(),
        Some("libero_90/KITCHEN_SCENE9_turn_on_the_stove")
    );
    // Each resolves to its own scene, not to LIBERO-Goal's "turn on the stove".
    let backend = stellar_sim::SimBackend::for_tasks(&tasks);
    assert_eq!(backend, Some(stellar_sim::SimBackend::Libero));
    let sim_names: Vec<Option<String>> = tasks
        .iter()
        .map(|t| stellar_sim::SimBackend::Libero.task_name(t))
        .collect();
    assert_eq!(
        sim_names,
        names
            .iter()
            .map(|n| n.map(str::to_string))
            .collect::<Vec<_>>()
    );

    // LIBERO-Goal with the published (BDDL) wording: named, and known to LIBERO.
    let goal = dir.path().join("goal");
    let o = stellar(&[
        "import",
        &dir.path()
            .join("libero_goal_published")
            .display()
            .to_string(),
        "--out",
        &goal.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let tasks = LeRobotDataset::open(&goal).unwrap().spec().tasks.clone();
    assert_eq!(
        tasks[0].name.as_deref(),
        Some("libero_goal/open_the_middle_drawer_of_the_cabinet")
    );
    assert_eq!(tasks[0].instruction, "open the middle layer of the drawer");
    assert_eq!(
        stellar_sim::SimBackend::for_tasks(&tasks),
        Some(stellar_sim::SimBackend::Libero)
    );
    // Without the names (a dataset imported before they were kept), the BDDL wording alone
    // still resolves.
    let unnamed: Vec<stellar_data::Task> = tasks
        .iter()
        .map(|t| stellar_data::Task {
            name: None,
            ..t.clone()
        })
        .collect();
    assert_eq!(
        stellar_sim::SimBackend::Libero
            .task_name(&unnamed[1])
            .as_deref(),
        Some("libero_goal/put_the_cream_cheese_in_the_bowl")
    );
}
