//! The three layouts read from files h5py wrote: every decoded value equals what the script
//! wrote (expected.json beside the files).
#![allow(clippy::unwrap_used)]

mod common;
use stellar_data::Image;
use stellar_video::psnr;

use serde_json::Value;
use stellar_data::{Episode, EpisodeSource};
use stellar_hdf5::{Hdf5Config, Hdf5Format, Hdf5Source, RobomimicLayout};

use common::{expected, fixtures, rows};

fn read_all(source: Hdf5Source) -> Vec<Episode> {
    source.map(|e| e.unwrap()).collect()
}

/// Checks state, action and camera pixels of `ep` against the script's record.
fn check_episode(ep: &Episode, want: &Value, rotated: bool) {
    let n = want["frames"].as_u64().unwrap() as usize;
    assert_eq!(ep.len(), n, "{}", want["group"]);
    let actions = rows(&want["actions"]);
    let state = rows(&want["state"]);
    for (i, f) in ep.frames.iter().enumerate() {
        assert_eq!(f.action, actions[i], "frame {i} action");
        assert_eq!(f.state, state[i], "frame {i} state");
    }
    for (camera, frames) in want["cameras"].as_object().unwrap() {
        for (i, rec) in frames.as_array().unwrap().iter().enumerate() {
            let img = &ep.frames[i].images[camera];
            let sum: u64 = img.data().iter().map(|&b| u64::from(b)).sum();
            assert_eq!(
                sum,
                rec["sum"].as_u64().unwrap(),
                "{camera} frame {i} byte sum"
            );
            for px in rec["pixels"].as_array().unwrap() {
                let (y, x) = (
                    px[0].as_u64().unwrap() as usize,
                    px[1].as_u64().unwrap() as usize,
                );
                let (y, x) = if rotated {
                    (img.height() - 1 - y, img.width() - 1 - x)
                } else {
                    (y, x)
                };
                for c in 0..3 {
                    assert_eq!(
                        u64::from(img.get(y, x, c).unwrap()),
                        px[2][c].as_u64().unwrap(),
                        "{camera} frame {i} pixel ({y}, {x}) channel {c}"
                    );
                }
            }
        }
    }
}

#[test]
fn libero_folder_is_one_task_per_file_with_problem_info_language_and_demos_in_numeric_order() {
    let src = Hdf5Source::open(&fixtures().join("libero"), &Hdf5Config::default()).unwrap();
    assert_eq!(src.format(), Hdf5Format::Libero);
    let spec = src.spec().clone();
    let want = expected()["libero"].as_array().unwrap();
    // Tasks: one per file, in file-name order, the instruction from data@problem_info.
    let instructions: Vec<&str> = spec.tasks.iter().map(|t| t.instruction.as_str()).collect();
    let want_instr: Vec<&str> = want
        .iter()
        .map(|f| f["instruction"].as_str().unwrap())
        .collect();
    assert_eq!(instructions, want_instr);
    // Names: `<suite>/<stem>` of data@bddl_file_name (chiliocosm/bddl_files/libero_10/...).
    let names: Vec<Option<&str>> = spec.tasks.iter().map(|t| t.name.as_deref()).collect();
    let want_names: Vec<Option<&str>> = want.iter().map(|f| f["name"].as_str()).collect();
    assert_eq!(names, want_names);
    assert!(names[0].unwrap().starts_with("libero_10/KITCHEN_SCENE3_"));
    assert_eq!(spec.fps, 20.0, "env_args.env_kwargs.control_freq");
    // LeRobot's LIBERO names: 8-d state, cameras image and wrist_image at 128x128.
    assert_eq!(spec.feature("observation.state").unwrap().shape, vec![8]);
    assert_eq!(spec.feature("action").unwrap().shape, vec![7]);
    for cam in ["image", "wrist_image"] {
        let f = spec.feature(&format!("observation.images.{cam}")).unwrap();
        assert_eq!(f.shape, vec![128, 128, 3]);
    }
    let total: usize = want
        .iter()
        .flat_map(|f| f["episodes"].as_array().unwrap())
        .map(|e| e["frames"].as_u64().unwrap() as usize)
        .sum();
    assert_eq!(spec.num_frames, total);
    let episodes = read_all(src);
    let want_eps: Vec<(&Value, &str)> = want
        .iter()
        .flat_map(|f| {
            f["episodes"]
                .as_array()
                .unwrap()
                .iter()
                .map(move |e| (e, f["instruction"].as_str().unwrap()))
        })
        .collect();
    assert_eq!(episodes.len(), want_eps.len());
    assert_eq!(spec.num_episodes, want_eps.len());
    // demo_10 and demo_11 come after demo_9 (libhdf5 lists them by name).
    let groups: Vec<&str> = episodes
        .iter()
        .map(|e| e.metadata["hdf5_group"].as_str().unwrap())
        .collect();
    let want_groups: Vec<&str> = want_eps
        .iter()
        .map(|(e, _)| e["group"].as_str().unwrap())
        .collect();
    assert_eq!(groups, want_groups);
    assert!(groups.contains(&"data/demo_11"));
    for (i, (ep, (want, instruction))) in episodes.iter().zip(&want_eps).enumerate() {
        assert_eq!(ep.index, i);
        assert_eq!(ep.task.instruction, *instruction);
        assert_eq!(ep.success, Some(true), "dones[-1] = 1");
        assert_eq!(ep.metadata["tag"], "libero-v1");
        assert_eq!(ep.frames[1].timestamp, 1.0 / 20.0);
        // LIBERO renders upside down: the reader turns images upright, as LeRobot's LIBERO does.
        check_episode(ep, want, true);
    }
}

#[test]
fn libero_layout_without_rotation_keeps_images_as_stored() {
    let mut cfg = Hdf5Config::default();
    cfg.libero.rotate_180 = false;
    let file = fixtures()
        .join("libero")
        .join("LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket_demo.hdf5");
    let episodes = read_all(Hdf5Source::open(&file, &cfg).unwrap());
    let want = &expected()["libero"][1]["episodes"];
    assert_eq!(episodes.len(), want.as_array().unwrap().len());
    for (ep, w) in episodes.iter().zip(want.as_array().unwrap()) {
        check_episode(ep, w, false);
    }
}

#[test]
fn libero_state_only_when_cameras_are_dropped() {
    let cfg = Hdf5Config::default().without_cameras();
    let src = Hdf5Source::open(&fixtures().join("libero"), &cfg).unwrap();
    assert_eq!(src.spec().cameras().count(), 0);
    let ep = read_all(src).remove(0);
    assert!(ep.frames.iter().all(|f| f.images.is_empty()));
    check_episode(
        &ep,
        &serde_json::json!({
            "group": "data/demo_0",
            "frames": expected()["libero"][0]["episodes"][0]["frames"],
            "actions": expected()["libero"][0]["episodes"][0]["actions"],
            "state": expected()["libero"][0]["episodes"][0]["state"],
            "cameras": {},
        }),
        true,
    );
}

#[test]
fn robomimic_file_reads_gzip_images_and_names_the_task_by_environment() {
    let file = fixtures().join("robomimic").join("lift_image.hdf5");
    let src = Hdf5Source::open(&file, &Hdf5Config::default()).unwrap();
    assert_eq!(src.format(), Hdf5Format::Robomimic);
    let spec = src.spec().clone();
    assert_eq!(spec.tasks.len(), 1);
    assert_eq!(spec.tasks[0].instruction, "Lift");
    assert_eq!(spec.feature("observation.state").unwrap().shape, vec![9]);
    assert_eq!(
        spec.feature("observation.images.agentview").unwrap().shape,
        vec![84, 84, 3]
    );
    let want = expected()["robomimic"]["episodes"].as_array().unwrap();
    let episodes = read_all(src);
    assert_eq!(episodes.len(), want.len());
    for (ep, w) in episodes.iter().zip(want) {
        check_episode(ep, w, false);
    }
    // An instruction given replaces the environment's name.
    let mut cfg = Hdf5Config::default();
    cfg.robomimic.instruction = Some("lift the cube".into());
    let src = Hdf5Source::open(&file, &cfg).unwrap();
    assert_eq!(src.spec().tasks[0].instruction, "lift the cube");
}

#[test]
fn a_robomimic_filter_key_reads_only_the_demonstrations_it_lists() {
    let file = fixtures().join("robomimic").join("lift_image.hdf5");
    let mut cfg = Hdf5Config::default();
    cfg.robomimic.filter_key = Some("valid".into());
    let episodes = read_all(Hdf5Source::open(&file, &cfg).unwrap());
    let groups: Vec<&str> = episodes
        .iter()
        .map(|e| e.metadata["hdf5_group"].as_str().unwrap())
        .collect();
    assert_eq!(groups, vec!["data/demo_3"]);
    check_episode(&episodes[0], &expected()["robomimic"]["episodes"][3], false);
    cfg.robomimic.filter_key = Some("train".into());
    assert_eq!(read_all(Hdf5Source::open(&file, &cfg).unwrap()).len(), 3);
    // An unknown key names the file and the path, and lists the keys there are.
    cfg.robomimic.filter_key = Some("20_percent".into());
    let err = Hdf5Source::open(&file, &cfg).unwrap_err().to_string();
    assert!(
        err.contains("lift_image.hdf5")
            && err.contains("mask/20_percent")
            && err.contains("train, valid"),
        "{err}"
    );
}

#[test]
fn robomimic_layout_reads_other_obs_keys_as_state() {
    let file = fixtures().join("robomimic").join("lift_image.hdf5");
    let mut cfg = Hdf5Config::default().without_cameras();
    cfg.robomimic = RobomimicLayout {
        state_keys: vec!["robot0_joint_pos".into(), "object".into()],
        ..cfg.robomimic
    };
    let src = Hdf5Source::open(&file, &cfg).unwrap();
    assert_eq!(
        src.spec().feature("observation.state").unwrap().shape,
        vec![17]
    );
    assert_eq!(src.spec().cameras().count(), 0);
    assert_eq!(read_all(src).len(), 4);
}

#[test]
fn per_demo_language_attributes_make_a_file_of_several_tasks() {
    let file = fixtures().join("multitask").join("kitchen.hdf5");
    let src = Hdf5Source::open(&file, &Hdf5Config::default()).unwrap();
    let tasks: Vec<(&str, Option<&str>)> = src
        .spec()
        .tasks
        .iter()
        .map(|t| (t.instruction.as_str(), t.name.as_deref()))
        .collect();
    assert_eq!(
        tasks,
        vec![
            ("open the top drawer", None),
            ("put the bowl on the plate", None)
        ]
    );
    let want = expected()["multitask"]["episodes"].as_array().unwrap();
    let episodes = read_all(src);
    assert_eq!(episodes.len(), want.len());
    for (ep, w) in episodes.iter().zip(want) {
        assert_eq!(ep.task.instruction, w["instruction"].as_str().unwrap());
        assert_eq!(
            ep.task.index,
            usize::from(ep.task.instruction != "open the top drawer")
        );
        check_episode(ep, w, false);
    }
}

#[test]
fn agibot_folder_reads_tasks_by_id_episodes_by_id_and_holds_sparse_commands() {
    let root = fixtures().join("agibot");
    let src = Hdf5Source::open(&root, &Hdf5Config::default()).unwrap();
    assert_eq!(src.format(), Hdf5Format::Agibot);
    let spec = src.spec().clone();
    assert_eq!(spec.fps, 30.0, "the rate the timestamps show");
    let state = spec.feature("observation.state").unwrap();
    assert_eq!(state.shape, vec![16]);
    let names = state.names.as_ref().unwrap();
    assert_eq!(names[0], "idx21_arm_l_joint1");
    assert_eq!(names[13], "idx67_arm_r_joint7");
    assert_eq!(names[15], "right_gripper");
    assert_eq!(spec.feature("action").unwrap().shape, vec![16]);
    for camera in ["head", "hand_left", "hand_right"] {
        let f = spec
            .feature(&format!("observation.images.{camera}"))
            .unwrap();
        assert_eq!(f.shape, vec![48, 64, 3], "{camera}");
    }
    let want = expected()["agibot"].as_array().unwrap();
    let tasks: Vec<(&str, Option<&str>)> = spec
        .tasks
        .iter()
        .map(|t| (t.instruction.as_str(), t.name.as_deref()))
        .collect();
    assert_eq!(
        tasks,
        vec![
            ("Pickup items in the supermarket", Some("task_327")),
            ("Clear the countertop waste", Some("task_352")),
        ]
    );
    let episodes = read_all(src);
    assert_eq!(episodes.len(), want.len());
    for (ep, w) in episodes.iter().zip(want) {
        assert_eq!(ep.metadata["episode_id"], w["episode_id"]);
        assert_eq!(ep.task.instruction, w["instruction"].as_str().unwrap());
        assert_eq!(
            ep.metadata["label_info"]["action_config"][1]["skill"],
            "Place"
        );
        let stamps: Vec<f32> = w["timestamps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_f64().unwrap() as f32)
            .collect();
        let have: Vec<f32> = ep.frames.iter().map(|f| f.timestamp).collect();
        for (a, b) in have.iter().zip(&stamps) {
            assert!((a - b).abs() < 1e-6, "timestamp {a} vs {b}");
        }
        // The third episode of each task stores its joint commands sparsely (every third
        // frame, beside the index): they are held until the next.
        check_episode(
            ep,
            &serde_json::json!({
                "group": w["path"],
                "frames": w["frames"],
                "actions": w["actions"],
                "state": w["state"],
                "cameras": {},
            }),
            false,
        );
        // Every frame's camera images: the H.264 frames the ffmpeg CLI encoded from known
        // pictures, each within 30 dB PSNR of its picture and closer to it than to the
        // pictures before and after it.
        let cameras = w["cameras"].as_object().unwrap();
        assert_eq!(cameras.len(), 3);
        for (stem, c) in cameras {
            let name = stem.strip_suffix("_color").unwrap();
            let (h, wd) = (
                c["height"].as_u64().unwrap() as usize,
                c["width"].as_u64().unwrap() as usize,
            );
            let raw = std::fs::read(c["frames"].as_str().unwrap()).unwrap();
            let pictures: Vec<Image> = raw
                .chunks(h * wd * 3)
                .map(|b| Image::new(h, wd, 3, b.to_vec()).unwrap())
                .collect();
            assert_eq!(pictures.len(), ep.frames.len());
            for (i, frame) in ep.frames.iter().enumerate() {
                let got = &frame.images[name];
                let own = psnr(got, &pictures[i]);
                assert!(own >= 30.0, "{stem} frame {i}: {own:.1} dB");
                for j in [i.wrapping_sub(1), i + 1] {
                    if let Some(other) = pictures.get(j) {
                        assert!(
                            own > psnr(got, other),
                            "{stem} frame {i} is nearer frame {j}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn libero_90_files_of_one_instruction_are_two_tasks_named_by_their_bddl_files() {
    let mut src =
        Hdf5Source::open(&fixtures().join("libero_90_shared"), &Hdf5Config::default()).unwrap();
    let tasks: Vec<(String, Option<String>)> = src
        .spec()
        .tasks
        .iter()
        .map(|t| (t.instruction.clone(), t.name.clone()))
        .collect();
    let stove = "turn on the stove".to_string();
    assert_eq!(
        tasks,
        vec![
            (
                stove.clone(),
                Some("libero_90/KITCHEN_SCENE3_turn_on_the_stove".into())
            ),
            (
                stove,
                Some("libero_90/KITCHEN_SCENE9_turn_on_the_stove".into())
            ),
        ]
    );
    // Each file's demonstrations carry their own file's task.
    let n = src.spec().num_episodes;
    assert_eq!(n, 6);
    let by_episode: Vec<usize> = (0..n)
        .map(|p| src.read_episode(p).unwrap().task.index)
        .collect();
    assert_eq!(by_episode, vec![0, 0, 0, 1, 1, 1]);
}

#[test]
fn libero_goal_files_with_the_published_wording_are_named_by_bddl_file_or_env_args() {
    let src = Hdf5Source::open(
        &fixtures().join("libero_goal_published"),
        &Hdf5Config::default(),
    )
    .unwrap();
    let want = expected()["libero_goal_published"].as_array().unwrap();
    let got: Vec<(&str, Option<&str>)> = src
        .spec()
        .tasks
        .iter()
        .map(|t| (t.instruction.as_str(), t.name.as_deref()))
        .collect();
    let want: Vec<(&str, Option<&str>)> = want
        .iter()
        .map(|f| (f["instruction"].as_str().unwrap(), f["name"].as_str()))
        .collect();
    assert_eq!(got, want);
    // The second file has no data@bddl_file_name: env_args.bddl_file names it.
    assert_eq!(
        got[1],
        (
            "put the cream cheese on the bowl",
            Some("libero_goal/put_the_cream_cheese_in_the_bowl")
        )
    );
}

#[test]
fn bddl_paths_name_libero_tasks() {
    use stellar_hdf5::robomimic::libero_name_from_bddl as name;
    assert_eq!(
        name("chiliocosm/bddl_files/libero_goal/turn_on_the_stove.bddl").as_deref(),
        Some("libero_goal/turn_on_the_stove")
    );
    assert_eq!(
        name("C:\\LIBERO\\bddl_files\\libero_90\\KITCHEN_SCENE3_turn_on_the_stove.bddl").as_deref(),
        Some("libero_90/KITCHEN_SCENE3_turn_on_the_stove")
    );
    // A folder that is not a suite (a LIBERO-PRO variant) leaves the stem alone.
    assert_eq!(
        name("bddl_files/libero_goal_swap/turn_on_the_stove.bddl").as_deref(),
        Some("turn_on_the_stove")
    );
    assert_eq!(name("").as_deref(), None);
    assert_eq!(name("/").as_deref(), None);
}
