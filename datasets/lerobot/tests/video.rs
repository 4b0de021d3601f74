//! Video features: the reader on the checked-in LeRobot v3.0 sample that LeRobot's own writer
//! encoded (`tests/data/video_sample`, made by `python/write_video_sample.py`: three episodes
//! of the moving test pattern in ONE AV1 file, so each episode's `from_timestamp` matters),
//! the errors of a damaged copy, and the writer's AV1 cameras read back.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use arrow::array::{AsArray, Float64Array, RecordBatch};
use arrow::datatypes::Float64Type;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use sha2::{Digest, Sha256};
use stellar_data::{Episode, Frame, Image, Task};
use stellar_lerobot::{
    CameraSpec, EncoderSettings, LeRobotDataset, LeRobotWriter, VideoCodec, WriterConfig,
};
use stellar_video::pattern::pattern;
use stellar_video::{probe, psnr};

fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
}

fn sample() -> PathBuf {
    manifest_dir().join("tests/data/video_sample")
}

const CAMERA: &str = "front";
const VIDEO: &str = "videos/observation.images.front/chunk-000/file-000.mp4";
const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";

/// Asserts every frame's image is ≥ 30 dB from `source(episode, t)` and nearer to it than to
/// the frames beside it; returns the lowest PSNR.
fn assert_frames_match(
    eps: &[Episode],
    camera: &str,
    source: impl Fn(usize, usize) -> Image,
) -> f64 {
    let mut worst = f64::INFINITY;
    for (e, ep) in eps.iter().enumerate() {
        for (t, f) in ep.frames.iter().enumerate() {
            let img = &f.images[camera];
            let own = psnr(img, &source(e, t));
            assert!(own >= 30.0, "episode {e} frame {t}: {own:.2} dB");
            for n in [t.wrapping_sub(1), t + 1] {
                if n < ep.len() {
                    let other = psnr(img, &source(e, n));
                    assert!(
                        own > other,
                        "episode {e} frame {t}: {own:.2} dB, frame {n} {other:.2} dB"
                    );
                }
            }
            worst = worst.min(own);
        }
    }
    worst
}

#[test]
fn lerobot_encoded_sample_decodes_every_frame_of_every_episode() -> Result<()> {
    let expected =
        common::read_json(&manifest_dir().join("tests/data/video_sample_expected.json"))?;
    // The Rust pattern is the one LeRobot encoded.
    for (e, hashes) in expected["frame_sha256"]
        .as_array()
        .context("hashes")?
        .iter()
        .enumerate()
    {
        for (t, h) in hashes
            .as_array()
            .context("episode hashes")?
            .iter()
            .enumerate()
        {
            let got = format!("{:x}", Sha256::digest(pattern(e, t, 64).data()));
            assert_eq!(Some(got.as_str()), h.as_str(), "episode {e} frame {t}");
        }
    }
    let ds = LeRobotDataset::open(sample())?;
    assert!(ds.warnings().is_empty(), "{:?}", ds.warnings());
    // All three episodes share one file, each at its own window.
    let windows: Vec<(f64, f64)> = ds
        .episodes()
        .iter()
        .map(|e| {
            let v = &e.videos["observation.images.front"];
            assert_eq!((v.chunk_index, v.file_index), (0, 0));
            (v.from_timestamp, v.to_timestamp)
        })
        .collect();
    let fps = 15.0;
    assert_eq!(windows.len(), 3);
    assert!(
        (windows[1].0 - 20.0 / fps).abs() < 1e-9 && (windows[2].0 - 44.0 / fps).abs() < 1e-9,
        "{windows:?}"
    );
    let info = probe(sample().join(VIDEO))?;
    assert_eq!(
        (info.codec.as_str(), info.pix_fmt.as_str(), info.frames),
        ("av1", "yuv420p", 60)
    );
    let eps: Vec<Episode> = ds.stream().collect::<stellar_data::Result<_>>()?;
    assert_eq!(
        eps.iter().map(Episode::len).collect::<Vec<_>>(),
        vec![20, 24, 16]
    );
    let worst = assert_frames_match(&eps, CAMERA, |e, t| pattern(e, t, 64));
    eprintln!("LeRobot-written AV1 sample: lowest PSNR {worst:.2} dB over 60 frames");
    // Random access gives the streamed images.
    let ds = LeRobotDataset::open(sample())?;
    let two = ds.read_episode(2)?;
    assert_eq!(two.frames, eps[2].frames);
    Ok(())
}

/// A copy of the sample to damage.
fn copy_sample() -> Result<tempfile::TempDir> {
    fn copy(from: &Path, to: &Path) -> Result<()> {
        std::fs::create_dir_all(to)?;
        for e in std::fs::read_dir(from)? {
            let p = e?.path();
            let q = to.join(p.file_name().context("name")?);
            if p.is_dir() {
                copy(&p, &q)?;
            } else {
                std::fs::copy(&p, &q)?;
            }
        }
        Ok(())
    }
    let dir = tempfile::tempdir()?;
    copy(&sample(), dir.path())?;
    Ok(dir)
}

fn read_error(root: &Path, episode: usize) -> Result<String> {
    match LeRobotDataset::open(root)?.read_episode(episode) {
        Ok(_) => bail!("episode {episode} read from a damaged dataset"),
        Err(e) => Ok(e.to_string()),
    }
}

#[test]
fn missing_truncated_and_corrupt_videos_are_errors_naming_feature_and_file() -> Result<()> {
    let feature = "video feature `observation.images.front`";
    // Missing.
    let d = copy_sample()?;
    std::fs::remove_file(d.path().join(VIDEO))?;
    let msg = read_error(d.path(), 0)?;
    assert!(
        msg.contains(feature) && msg.contains("missing") && msg.contains(VIDEO),
        "{msg}"
    );
    // Truncated: the first episode still reads, the last one's frames are gone.
    let d = copy_sample()?;
    let p = d.path().join(VIDEO);
    let bytes = std::fs::read(&p)?;
    std::fs::write(&p, &bytes[..bytes.len() * 3 / 5])?;
    LeRobotDataset::open(d.path())?.read_episode(0)?;
    let msg = read_error(d.path(), 2)?;
    assert!(msg.contains(feature) && msg.contains(VIDEO), "{msg}");
    // Corrupt data in the middle of the file.
    let d = copy_sample()?;
    let p = d.path().join(VIDEO);
    let mut bytes = std::fs::read(&p)?;
    let n = bytes.len();
    bytes[n / 3..n * 2 / 3].fill(0xff);
    std::fs::write(&p, &bytes)?;
    let msgs: Vec<String> = (0..3)
        .filter_map(|e| read_error(d.path(), e).ok())
        .collect();
    assert!(!msgs.is_empty(), "every episode read from a corrupt video");
    for m in &msgs {
        assert!(m.contains(feature) && m.contains(VIDEO), "{m}");
    }
    // Not a video at all.
    let d = copy_sample()?;
    std::fs::write(d.path().join(VIDEO), b"garbage")?;
    let msg = read_error(d.path(), 1)?;
    assert!(msg.contains(feature) && msg.contains(VIDEO), "{msg}");
    Ok(())
}

/// Rewrites the episode table with `column`'s value of episode `ep` set to `value`.
fn set_episode_value(root: &Path, column: &str, ep: usize, value: f64) -> Result<()> {
    let path = root.join(EPISODES_FILE);
    let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path)?)?.build()?;
    let batches: Vec<RecordBatch> = reader.collect::<std::result::Result<_, _>>()?;
    let schema = batches.first().context("empty episode table")?.schema();
    let mut w = ArrowWriter::try_new(std::fs::File::create(&path)?, schema.clone(), None)?;
    let mut row = 0;
    for b in batches {
        let i = schema.index_of(column)?;
        let old = b.column(i).as_primitive::<Float64Type>();
        let new: Float64Array = (0..old.len())
            .map(|r| Some(if row + r == ep { value } else { old.value(r) }))
            .collect();
        row += b.num_rows();
        let mut cols = b.columns().to_vec();
        cols[i] = Arc::new(new);
        w.write(&RecordBatch::try_new(schema.clone(), cols)?)?;
    }
    w.close()?;
    Ok(())
}

#[test]
fn timestamps_outside_the_video_or_the_episode_window_are_errors() -> Result<()> {
    let from = "videos/observation.images.front/from_timestamp";
    // Episode 2 (16 frames, 2.933..4.0 s) moved past the end of the file.
    let d = copy_sample()?;
    set_episode_value(d.path(), from, 2, 3.5)?;
    set_episode_value(
        d.path(),
        "videos/observation.images.front/to_timestamp",
        2,
        3.5 + 16.0 / 15.0,
    )?;
    let msg = read_error(d.path(), 2)?;
    assert!(
        msg.contains("video feature `observation.images.front`")
            && msg.contains("timestamp")
            && msg.contains(VIDEO),
        "{msg}"
    );
    // Half a frame off: no decoded frame within LeRobot's 1e-4 s.
    let d = copy_sample()?;
    set_episode_value(d.path(), from, 1, 20.5 / 15.0)?;
    let msg = read_error(d.path(), 1)?;
    assert!(
        msg.contains("beyond the tolerance") && msg.contains(VIDEO),
        "{msg}"
    );
    // A window shorter than the episode: its last frames would come from the next episode.
    let d = copy_sample()?;
    set_episode_value(
        d.path(),
        "videos/observation.images.front/to_timestamp",
        0,
        10.0 / 15.0,
    )?;
    let msg = read_error(d.path(), 0)?;
    assert!(
        msg.contains("outside the episode's window") && msg.contains(VIDEO),
        "{msg}"
    );
    Ok(())
}

/// Episodes of the moving pattern on two cameras (the wrist one a shifted sequence).
fn video_episodes(lens: &[usize], size: usize) -> Result<Vec<Episode>> {
    lens.iter()
        .enumerate()
        .map(|(e, &n)| {
            let frames = (0..n)
                .map(|t| Frame {
                    frame_index: t,
                    timestamp: t as f32 / 10.0,
                    state: vec![e as f32, t as f32],
                    action: vec![(t as f32).sin()],
                    images: BTreeMap::from([
                        (CAMERA.to_string(), pattern(e, t, size)),
                        ("wrist".to_string(), pattern(e + 5, t, size)),
                    ]),
                })
                .collect();
            Ok(Episode {
                index: e,
                task: Task {
                    index: 0,
                    instruction: if e == 1 { "close" } else { "open" }.into(),
                    name: None,
                },
                frames,
                success: Some(true),
                metadata: BTreeMap::new(),
            })
        })
        .collect()
}

/// A writer config for [`video_episodes`] with LeRobot's AV1 settings.
fn video_config(size: usize) -> WriterConfig {
    let cam = |name: &str| CameraSpec {
        name: name.into(),
        height: size,
        width: size,
    };
    WriterConfig::new(
        10,
        vec!["s0".into(), "s1".into()],
        vec!["a0".into()],
        vec![cam(CAMERA), cam("wrist")],
    )
    .with_video(Some(EncoderSettings::lerobot()))
}

#[test]
fn writer_stores_cameras_as_av1_video_that_reads_back_within_30_db() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("ds");
    let eps = video_episodes(&[12, 9, 15], 64)?;
    let mut w = LeRobotWriter::create(&root, video_config(64))?;
    for e in &eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    // LeRobot's layout: one file per camera holding every episode; no image columns.
    let info = common::read_json(&root.join("meta/info.json"))?;
    assert_eq!(info["video_path"], stellar_lerobot::keys::VIDEO_PATH_V30);
    let f = &info["features"]["observation.images.front"];
    assert_eq!(f["dtype"], "video");
    assert_eq!(f["info"]["video.codec"], "av1");
    assert_eq!(f["info"]["video.pix_fmt"], "yuv420p");
    assert_eq!(f["info"]["video.fps"], 10);
    for cam in ["front", "wrist"] {
        let p = root.join(format!(
            "videos/observation.images.{cam}/chunk-000/file-000.mp4"
        ));
        let v = probe(&p)?;
        assert_eq!(
            (v.codec.as_str(), v.width, v.frames),
            ("av1", 64, 36),
            "{cam}"
        );
    }
    let ds = LeRobotDataset::open(&root)?;
    assert!(ds.warnings().is_empty(), "{:?}", ds.warnings());
    let windows: Vec<(f64, f64)> = ds
        .episodes()
        .iter()
        .map(|e| {
            let v = &e.videos["observation.images.wrist"];
            (v.from_timestamp, v.to_timestamp)
        })
        .collect();
    assert_eq!(windows, vec![(0.0, 1.2), (1.2, 2.1), (2.1, 3.6)]);
    let back: Vec<Episode> = ds.stream().collect::<stellar_data::Result<_>>()?;
    for (b, e) in back.iter().zip(&eps) {
        assert_eq!(b.len(), e.len());
        assert_eq!(b.task.instruction, e.task.instruction);
        for (fb, fe) in b.frames.iter().zip(&e.frames) {
            assert_eq!(
                (fb.timestamp, &fb.state, &fb.action),
                (fe.timestamp, &fe.state, &fe.action)
            );
        }
    }
    let front = assert_frames_match(&back, CAMERA, |e, t| pattern(e, t, 64));
    let wrist = assert_frames_match(&back, "wrist", |e, t| pattern(e + 5, t, 64));
    eprintln!("writer AV1 round trip: lowest PSNR front {front:.2} dB, wrist {wrist:.2} dB");
    Ok(())
}

#[test]
fn writer_video_refuses_odd_sizes_and_off_grid_timestamps() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // yuv420p needs even sizes: the first episode fails, naming the camera.
    let mut w = LeRobotWriter::create(dir.path().join("odd"), video_config(63))?;
    let msg = w
        .add_episode(&video_episodes(&[3], 63)?[0])
        .err()
        .context("odd size accepted")?
        .to_string();
    assert!(
        msg.contains("video feature `observation.images.front`") && msg.contains("63x63"),
        "{msg}"
    );
    // Timestamps off i / fps cannot map to video frames.
    let mut w = LeRobotWriter::create(dir.path().join("ts"), video_config(16))?;
    let mut ep = video_episodes(&[4], 16)?.remove(0);
    ep.frames[2].timestamp = 0.25;
    let msg = w
        .add_episode(&ep)
        .err()
        .context("off-grid timestamp accepted")?
        .to_string();
    assert!(msg.contains("frame 2") && msg.contains("i / fps"), "{msg}");
    // Other codecs write too (H.264 here), and read back.
    let root = dir.path().join("h264");
    let mut w = LeRobotWriter::create(
        &root,
        video_config(32).with_video(Some(EncoderSettings::with_codec(VideoCodec::H264))),
    )?;
    let eps = video_episodes(&[6, 5], 32)?;
    for e in &eps {
        w.add_episode(e)?;
    }
    w.finish()?;
    let back: Vec<Episode> = LeRobotDataset::open(&root)?
        .stream()
        .collect::<stellar_data::Result<_>>()?;
    assert_frames_match(&back, CAMERA, |e, t| pattern(e, t, 32));
    Ok(())
}
