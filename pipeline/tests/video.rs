//! Camera videos through the CLI: `stellar run` trains on the checked-in LeRobot v3.0 dataset
//! whose camera LeRobot's own writer stored as AV1 (`datasets/lerobot/tests/data/video_sample`),
//! on decoded images; `stellar import --video av1` writes a LIBERO HDF5 folder's cameras as AV1
//! video (files h5py wrote, `datasets/hdf5/python/write_fixtures.py`) that decodes close to the
//! PNG import of the same data and trains through `stellar run --eval offline`.
#![allow(clippy::unwrap_used)]

use stellar_video::psnr;

mod common;
use common::{
    assert_camera_in_checkpoint, read_episodes, repo, run_er as run, stellar_with as stellar, text,
    tiny_config, write_hdf5_fixtures,
};

#[test]
fn a_lerobot_dataset_with_av1_cameras_trains_through_stellar_run() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path());
    let data = repo().join("datasets/lerobot/tests/data/video_sample");
    let out = dir.path().join("out");
    // Two tasks, one of a single episode: nothing to hold out, so no evaluation.
    let o = run(&data, &config, &out, "none");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("evaluation: none"), "{log}");
    assert_camera_in_checkpoint(&out, "front");
    for task in 0..2 {
        assert!(
            out.join(format!(
                "checkpoints/er_seed0/task_{task}/policy.safetensors"
            ))
            .is_file(),
            "task {task}: {log}"
        );
    }
}

#[test]
fn import_with_video_av1_writes_video_cameras_that_train_offline() {
    let dir = tempfile::tempdir().unwrap();
    // LIBERO files, their cameras at 64 x 64.
    write_hdf5_fixtures(
        dir.path(),
        &["--demos", "4", "--frames", "12", "--image-size", "64"],
    );
    let libero = dir.path().join("libero").display().to_string();
    let (png, av1) = (dir.path().join("png"), dir.path().join("av1"));
    let o = stellar(&["import", &libero, "--out", &png.display().to_string()]);
    assert!(o.status.success(), "{}", text(&o));
    let o = stellar(&[
        "import",
        &libero,
        "--video",
        "av1",
        "--out",
        &av1.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o));

    // LeRobot's video layout: `video` features with their codec, one mp4 per camera.
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(av1.join("meta/info.json")).unwrap())
            .unwrap();
    for cam in ["image", "wrist_image"] {
        let f = &info["features"][format!("observation.images.{cam}")];
        assert_eq!(f["dtype"], "video", "{cam}");
        assert_eq!(f["info"]["video.codec"], "av1", "{cam}");
        assert!(
            av1.join(format!(
                "videos/observation.images.{cam}/chunk-000/file-000.mp4"
            ))
            .is_file()
        );
    }
    // Decoded, every frame is its PNG twin up to AV1's loss and nearer to it than to the
    // frames beside it. The fixture's cameras carry uniform per-pixel noise (0..64 on each
    // channel), which CRF 30 smooths away: 22 dB measured, 20 asked here. The 30 dB criterion
    // is checked on camera-like frames in datasets/video and datasets/lerobot.
    let (a, b) = (read_episodes(&png), read_episodes(&av1));
    assert_eq!(a.len(), b.len());
    let mut worst = f64::INFINITY;
    for (ea, eb) in a.iter().zip(&b) {
        assert_eq!(ea.len(), eb.len());
        for (t, (fa, fb)) in ea.frames.iter().zip(&eb.frames).enumerate() {
            assert_eq!(
                (fa.timestamp, &fa.state, &fa.action),
                (fb.timestamp, &fb.state, &fb.action)
            );
            for (cam, img) in &fb.images {
                let own = psnr(img, &fa.images[cam]);
                for n in [t.wrapping_sub(1), t + 1] {
                    if let Some(other) = ea.frames.get(n) {
                        assert!(
                            own > psnr(img, &other.images[cam]),
                            "episode {} frame {t} {cam}",
                            ea.index
                        );
                    }
                }
                worst = worst.min(own);
            }
        }
    }
    eprintln!("LIBERO fixture, AV1 import vs PNG import: lowest PSNR {worst:.2} dB");
    assert!(worst >= 20.0, "lowest PSNR {worst:.2} dB");

    // And it trains, scored on held-out episodes.
    let config = tiny_config(dir.path());
    let out = dir.path().join("out");
    let o = run(&av1, &config, &out, "offline");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("evaluation: offline"), "{log}");
    assert_camera_in_checkpoint(&out, "wrist_image");
    assert!(out.join("R_er_seed0.csv").is_file(), "{log}");
}
