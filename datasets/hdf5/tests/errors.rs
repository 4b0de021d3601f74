//! Bad input (files written by h5py with a key removed, a dataset of the wrong shape, a NaN,
//! no language; a truncated file; a file that is not HDF5) is an error naming the file and the
//! HDF5 path, never a panic.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use stellar_data::EpisodeSource;
use stellar_hdf5::{Hdf5Config, Hdf5Source};

use common::fixtures;

/// The error of reading every episode of `path`.
fn error_of(path: &Path) -> String {
    let mut source = match Hdf5Source::open(path, &Hdf5Config::default()) {
        Ok(s) => s,
        Err(e) => return e.to_string(),
    };
    let n = source.spec().num_episodes;
    for i in 0..n {
        if let Err(e) = source.read_episode(i) {
            return e.to_string();
        }
    }
    panic!("{} read without error", path.display());
}

fn assert_names(err: &str, file: &Path, object: &str) {
    assert!(
        err.contains(&file.display().to_string()),
        "the error names the file {}: {err}",
        file.display()
    );
    assert!(err.contains(object), "the error names `{object}`: {err}");
}

#[test]
fn a_missing_obs_key_names_the_file_and_the_path() {
    let file = fixtures().join("bad/libero_missing_key.hdf5");
    let err = error_of(&file);
    assert_names(&err, &file, "data/demo_1/obs/gripper_states");
    assert!(err.contains("missing"), "{err}");
    // It lists what the group holds instead.
    assert!(err.contains("ee_states"), "{err}");
}

#[test]
fn a_dataset_of_the_wrong_length_names_the_file_and_the_path() {
    let file = fixtures().join("bad/libero_short_state.hdf5");
    let err = error_of(&file);
    assert_names(&err, &file, "data/demo_1/obs/ee_states");
    assert!(err.contains("shape"), "{err}");
}

#[test]
fn a_nan_action_names_the_file_the_path_and_the_position() {
    let file = fixtures().join("bad/libero_nan.hdf5");
    let err = error_of(&file);
    assert_names(&err, &file, "data/demo_1/actions");
    assert!(err.contains("row 2, column 3"), "{err}");
}

#[test]
fn a_file_without_language_or_environment_names_the_attribute() {
    let file = fixtures().join("bad/no_language.hdf5");
    let err = error_of(&file);
    assert_names(&err, &file, "data@problem_info");
}

#[test]
fn agibot_wrong_joint_count_names_the_episode_file_and_the_dataset() {
    let root = fixtures().join("bad/agibot_narrow_joints");
    let err = error_of(&root);
    assert_names(
        &err,
        &root.join("proprio_stats/352/648564/proprio_stats.h5"),
        "state/joint/position",
    );
    assert!(err.contains("[11, 13]"), "{err}");
}

#[test]
fn agibot_camera_video_shorter_than_the_episode_names_the_video_and_the_time() {
    let root = fixtures().join("bad/agibot_short_video");
    let err = error_of(&root);
    let video = root.join("observations/352/648564/videos/head_color.mp4");
    assert!(err.contains(&video.display().to_string()), "{err}");
    assert!(
        err.contains("timestamp") && err.contains("tolerance"),
        "{err}"
    );
}

#[test]
fn agibot_missing_action_names_the_episode_file_and_the_dataset() {
    let root = fixtures().join("bad/agibot_no_gripper_action");
    let err = error_of(&root);
    assert_names(
        &err,
        &root.join("proprio_stats/352/648564/proprio_stats.h5"),
        "action/effector/position",
    );
}

#[test]
fn a_truncated_file_and_a_file_that_is_not_hdf5_are_errors_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let good = fixtures().join("robomimic/lift_image.hdf5");
    let bytes = std::fs::read(&good).unwrap();
    let truncated = dir.path().join("truncated.hdf5");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let err = error_of(&truncated);
    assert!(err.contains(&truncated.display().to_string()), "{err}");

    let text = dir.path().join("notes.hdf5");
    std::fs::write(&text, "these are not HDF5 bytes\n").unwrap();
    let err = error_of(&text);
    assert_names(&err, &text, "not a readable HDF5 file");

    let missing = dir.path().join("absent.hdf5");
    let err = error_of(&missing);
    assert!(err.contains(&missing.display().to_string()), "{err}");
}

#[test]
fn an_agibot_episode_listed_without_its_file_is_skipped_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("agibot");
    copy_dir(&fixtures().join("agibot"), &root);
    std::fs::remove_dir_all(root.join("proprio_stats/327/648649")).unwrap();
    let src = Hdf5Source::open(&root, &Hdf5Config::default()).unwrap();
    assert_eq!(src.spec().num_episodes, 7);
    assert!(
        src.warnings()
            .iter()
            .any(|w| w.contains("episode 648649") && w.contains("absent")),
        "{:?}",
        src.warnings()
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}
