#![allow(clippy::unwrap_used)]
//! The reader on recordings written by independent tools: the PyPI `rosbags` package (its
//! rosbag2 MCAP storage) and `mcap-ros2-support`, with uncompressed, zstd and lz4 chunks, both
//! CDR byte orders, and camera topics (`sensor_msgs/msg/Image` rgb8, `CompressedImage` jpeg
//! and png). The files in `tests/fixtures/` and the JSON beside each (the values the writer
//! wrote) come from `scripts/python/write_mcap_fixtures.py` in the venv of
//! `scripts/mcap-env.sh`; the last test makes them again and checks them the same way.
//!
//! Joint values must match exactly, raw and PNG pixels exactly, JPEG pixels within
//! [`JPEG_TOLERANCE`] of PIL's (libjpeg's) decoding of the same bytes; resized frames within 1
//! of PIL's `Image.BOX`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use stellar_data::EpisodeSource;
use stellar_mcap::{
    CameraTopic, Error, InstructionSource, McapSource, Recording, RecordingLayout, read_recording,
    read_recording_bytes,
};
use stellar_ros2::{CompressedImage, Image as RosImage, JointState, Message};

/// Files holding the good episode, each a different writer / compression / byte order.
const GOOD: [&str; 5] = [
    "rosbags_plain",
    "rosbags_zstd",
    "rosbags_big_endian",
    "mcap_ros2_lz4",
    "mcap_ros2_zstd",
];
const STATE: &str = "/robot/joint_states";
const ARM: &str = "/robot/arm_cmd";
const GRIPPER: &str = "/robot/gripper_cmd";
const RAW: &str = "/camera/front/image_raw";
const JPEG: &str = "/camera/wrist/image_raw/compressed";
const PNG: &str = "/camera/top/image_raw/compressed";
/// Largest difference allowed between zune-jpeg's and libjpeg's decoding of one pixel value of
/// one JPEG (they differ in IDCT rounding and 4:2:0 chroma upsampling: up to 6 measured on
/// these frames, at sharp colour edges) ...
const JPEG_TOLERANCE: u8 = 8;
/// ... and of the mean absolute difference over a frame (0.49 measured).
const JPEG_MEAN_TOLERANCE: f64 = 1.0;
/// The grid rate: the state topic's own 50 Hz, so every frame falls on a state sample and the
/// state is the sample itself, not an interpolation.
const RATE_HZ: f64 = 50.0;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn sidecar(dir: &Path, name: &str) -> Value {
    let text = std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn layout(instruction: InstructionSource, resize: bool) -> RecordingLayout {
    let front = CameraTopic::new("front", RAW);
    RecordingLayout::new(
        vec![STATE.into()],
        vec![ARM.into(), GRIPPER.into()],
        instruction,
        RATE_HZ,
    )
    .with_cameras(vec![
        if resize { front.resized(5, 7) } else { front },
        CameraTopic::new("wrist", JPEG),
        CameraTopic::new("top", PNG),
    ])
}

fn by_topic() -> InstructionSource {
    InstructionSource::Topic("/task/instruction".into())
}

fn by_metadata() -> InstructionSource {
    InstructionSource::Metadata {
        name: "task".into(),
        key: "instruction".into(),
    }
}

/// Standard base64 (the sidecar's pixel encoding), decoded here to keep the test's
/// dependencies to the reader's own.
fn b64(s: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let digits: Vec<u8> = s.bytes().filter(|&c| c != b'=').map(value).collect();
    let mut out = Vec::new();
    for group in digits.chunks(4) {
        let n = group
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &d)| acc | u32::from(d) << (18 - 6 * i));
        out.extend(&n.to_be_bytes()[1..group.len()]);
    }
    out
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

/// Max and mean absolute difference of two pixel buffers.
fn diff(a: &[u8], b: &[u8]) -> (u8, f64) {
    assert_eq!(a.len(), b.len());
    let d: Vec<u8> = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).collect();
    let mean = d.iter().map(|&x| f64::from(x)).sum::<f64>() / d.len() as f64;
    (d.iter().copied().max().unwrap_or(0), mean)
}

/// Every message of the file, decoded one by one with stellar-ros2, against the sidecar:
/// joint names and positions bit for bit, every camera frame's header and size.
fn check_messages(path: &Path, card: &Value) {
    let bytes = std::fs::read(path).unwrap();
    let mut joints: BTreeMap<String, Vec<(u64, JointState)>> = BTreeMap::new();
    let mut cameras: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    let big = card["cdr_byte_order"] == "big";
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "cdr");
        assert_eq!(
            m.data[1],
            u8::from(!big),
            "{}: CDR byte order",
            path.display()
        );
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        match schema.name.as_str() {
            "sensor_msgs/msg/JointState" => {
                let js = JointState::decode(&m.data).unwrap();
                assert_eq!(js.stamp_ns as u64, m.log_time);
                joints
                    .entry(m.channel.topic.clone())
                    .or_default()
                    .push((m.log_time, js));
            }
            "sensor_msgs/msg/Image" => {
                let im = RosImage::decode(&m.data).unwrap();
                assert_eq!(
                    (im.height, im.width, im.encoding.as_str()),
                    (12, 16, "rgb8")
                );
                assert_eq!(im.frame_id, "front_camera");
                cameras
                    .entry(m.channel.topic.clone())
                    .or_default()
                    .push(m.log_time);
            }
            "sensor_msgs/msg/CompressedImage" => {
                let im = CompressedImage::decode(&m.data).unwrap();
                assert!(im.format == "jpeg" || im.format == "png", "{}", im.format);
                assert_eq!(im.stamp_ns as u64, m.log_time);
                cameras
                    .entry(m.channel.topic.clone())
                    .or_default()
                    .push(m.log_time);
            }
            "std_msgs/msg/String" => {
                let text = stellar_ros2::decode_string(&m.data).unwrap();
                assert_eq!(text, card["instruction"].as_str().unwrap());
            }
            other => panic!("{}: unexpected schema {other}", path.display()),
        }
    }
    let want = card["joint_topics"].as_object().unwrap();
    assert_eq!(
        joints.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (topic, got) in &mut joints {
        got.sort_by_key(|(t, _)| *t);
        let msgs = want[topic]["messages"].as_array().unwrap();
        assert_eq!(got.len(), msgs.len(), "{topic}");
        for ((t, js), m) in got.iter().zip(msgs) {
            assert_eq!(Some(*t), m["log_time"].as_u64(), "{topic}");
            assert_eq!(js.name, strings(&m["names"]), "{topic} at {t}");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&js.position),
                bits(&f64s(&m["position"])),
                "{topic} at {t}"
            );
        }
    }
    for (topic, times) in &mut cameras {
        times.sort_unstable();
        let want: Vec<u64> = card["camera_topics"][topic]["messages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["log_time"].as_u64().unwrap())
            .collect();
        assert_eq!(*times, want, "{topic}");
    }
}

/// The sample a zero-order hold takes at `t` from `(time, value)` pairs sorted by time.
fn held<T: Clone>(series: &[(u64, T)], t: u64) -> T {
    let i = series.partition_point(|(ts, _)| *ts <= t).saturating_sub(1);
    series[i].1.clone()
}

fn joint_series(card: &Value, topic: &str) -> Vec<(u64, Vec<f64>)> {
    card["joint_topics"][topic]["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["log_time"].as_u64().unwrap(), f64s(&m["position"])))
        .collect()
}

fn camera_series(card: &Value, topic: &str, key: &str) -> Vec<(u64, Vec<u8>)> {
    card["camera_topics"][topic]["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["log_time"].as_u64().unwrap(),
                b64(m[key].as_str().unwrap()),
            )
        })
        .collect()
}

/// The episode read with cameras against the sidecar: every frame's state, action and images.
/// Returns the largest JPEG difference to libjpeg's pixels seen: max and frame mean.
fn check_episode(rec: &Recording, card: &Value, resized: bool) -> (u8, f64) {
    let t0 = card["start_ns"].as_u64().unwrap();
    assert_eq!(rec.instruction, card["instruction"].as_str().unwrap());
    assert_eq!(rec.state_names, ["shoulder", "elbow", "wrist"]);
    assert_eq!(rec.action_names, ["shoulder", "elbow", "wrist", "gripper"]);
    // Every topic spans 0..=400 ms: 21 frames at 50 Hz.
    assert_eq!(rec.frames.len(), 21);
    let state = joint_series(card, STATE);
    let arm = joint_series(card, ARM);
    let gripper = joint_series(card, GRIPPER);
    let raw_key = if resized { "resized_b64" } else { "pixels_b64" };
    let raw = camera_series(card, RAW, raw_key);
    let png = camera_series(card, PNG, "pixels_b64");
    let jpeg_ref = camera_series(card, JPEG, "reference_b64");
    let jpeg_src = camera_series(card, JPEG, "pixels_b64");
    let (mut worst, mut worst_mean) = (0u8, 0f64);
    for (k, f) in rec.frames.iter().enumerate() {
        let t = t0 + k as u64 * 20_000_000;
        assert!((f64::from(f.timestamp) - k as f64 * 0.02).abs() < 1e-6);
        // On the grid the state is the sample itself; commands are held.
        let want_state: Vec<f32> = held(&state, t).iter().map(|&v| v as f32).collect();
        assert_eq!(f.state, want_state, "frame {k} state");
        let mut want_action = held(&arm, t);
        want_action.extend(held(&gripper, t));
        let want_action: Vec<f32> = want_action.iter().map(|&v| v as f32).collect();
        assert_eq!(f.action, want_action, "frame {k} action");
        assert_eq!(
            f.images.keys().collect::<Vec<_>>(),
            ["front", "top", "wrist"]
        );
        let front = &f.images["front"];
        if resized {
            assert_eq!(front.shape(), [5, 7, 3]);
            let (max, _) = diff(front.data(), &held(&raw, t));
            // PIL rounds in fixed point; 0 measured on these frames.
            assert!(
                max <= 1,
                "frame {k}: resize differs from PIL's BOX by {max}"
            );
        } else {
            assert_eq!(front.shape(), [12, 16, 3]);
            assert_eq!(front.data(), &held(&raw, t)[..], "frame {k} front (raw)");
        }
        assert_eq!(f.images["top"].shape(), [12, 16, 3]);
        assert_eq!(
            f.images["top"].data(),
            &held(&png, t)[..],
            "frame {k} top (png)"
        );
        let wrist = &f.images["wrist"];
        assert_eq!(wrist.shape(), [12, 16, 3]);
        let reference = held(&jpeg_ref, t);
        let (max, mean) = diff(wrist.data(), &reference);
        assert!(
            max <= JPEG_TOLERANCE && mean <= JPEG_MEAN_TOLERANCE,
            "frame {k}: JPEG pixels differ from libjpeg's by up to {max}, {mean:.3} on average"
        );
        // The loss against the pixels encoded is libjpeg's own, give or take.
        let source = held(&jpeg_src, t);
        let (_, ours) = diff(wrist.data(), &source);
        let (_, theirs) = diff(&reference, &source);
        assert!(
            (ours - theirs).abs() < 0.5,
            "frame {k}: JPEG error to the source {ours:.3}, libjpeg's {theirs:.3}"
        );
        worst = worst.max(max);
        worst_mean = worst_mean.max(mean);
    }
    (worst, worst_mean)
}

/// Every good file of `dir`: message by message, then as an episode (cameras at their own
/// size and resized), every writer and compression giving the same frames.
fn check_good_files(dir: &Path) {
    let mut episodes: Vec<(String, Recording)> = Vec::new();
    for name in GOOD {
        let path = dir.join(format!("{name}.mcap"));
        let card = sidecar(dir, name);
        check_messages(&path, &card);
        let rec = read_recording(&path, &layout(by_topic(), false))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let (jpeg_max, jpeg_mean) = check_episode(&rec, &card, false);
        eprintln!(
            "{name} ({}, {} chunks): JPEG differs from libjpeg by up to {jpeg_max}, {jpeg_mean:.3} on average",
            card["writer"], card["chunk_compression"]
        );
        let in_memory = read_recording_bytes(
            &path,
            &std::fs::read(&path).unwrap(),
            &layout(by_topic(), false),
        )
        .unwrap();
        assert_eq!(in_memory, rec);
        let small = read_recording(&path, &layout(by_topic(), true)).unwrap();
        check_episode(&small, &card, true);
        if card["metadata"].is_object() {
            let by_meta = read_recording(&path, &layout(by_metadata(), false)).unwrap();
            assert_eq!(by_meta.success, Some(true));
            assert_eq!(by_meta.frames, rec.frames);
            assert_eq!(by_meta.instruction, rec.instruction);
        }
        episodes.push((name.to_string(), rec));
    }
    let (first, reference) = &episodes[0];
    for (name, rec) in &episodes[1..] {
        assert!(
            rec.frames == reference.frames,
            "{name} reads differently from {first}"
        );
    }
}

#[test]
fn files_of_rosbags_and_mcap_ros2_support_read_as_their_writers_wrote_them() {
    check_good_files(&fixtures());
}

#[test]
fn a_folder_of_external_recordings_streams_episodes_with_camera_features() {
    let dir = tempfile::tempdir().unwrap();
    for name in GOOD {
        let file = format!("{name}.mcap");
        std::fs::copy(fixtures().join(&file), dir.path().join(&file)).unwrap();
    }
    let mut src = McapSource::open_dir(dir.path(), layout(by_topic(), true)).unwrap();
    let cameras: Vec<(&str, &[usize])> = src
        .spec()
        .cameras()
        .map(|f| (f.key.as_str(), f.shape.as_slice()))
        .collect();
    assert_eq!(
        cameras,
        [
            ("observation.images.front", &[5, 7, 3][..]),
            ("observation.images.wrist", &[12, 16, 3][..]),
            ("observation.images.top", &[12, 16, 3][..]),
        ]
    );
    let episodes: Vec<_> = src.by_ref().map(|e| e.unwrap()).collect();
    assert_eq!(episodes.len(), GOOD.len());
    assert!(episodes.iter().all(|e| e.task.index == 0 && e.len() == 21));
    assert_eq!(src.spec().num_frames, 21 * GOOD.len());
}

fn err(name: &str, l: &RecordingLayout) -> (Error, String) {
    let path = fixtures().join(format!("{name}.mcap"));
    let e = read_recording(&path, l).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains(&format!("{name}.mcap")),
        "no file name: {text}"
    );
    (e, text)
}

#[test]
fn a_nan_position_names_file_topic_and_joint() {
    let (_, e) = err("bad_nan", &layout(by_topic(), false));
    assert!(
        e.contains(&format!("topic `{STATE}`")) && e.contains("position[1] (elbow)"),
        "{e}"
    );
    assert!(
        e.contains("NaN") && e.contains("1700000000100000000"),
        "{e}"
    );
}

#[test]
fn an_unknown_schema_names_file_topic_and_schema() {
    let (e, text) = err("bad_schema", &layout(by_topic(), false));
    assert!(
        matches!(e, Error::Schema { ref topic, .. } if topic == ARM),
        "{text}"
    );
    assert!(text.contains("geometry_msgs/msg/Twist"), "{text}");
    // A camera topic of the wrong type says so too.
    let l = layout(by_metadata(), false)
        .with_cameras(vec![CameraTopic::new("front", "/task/instruction")]);
    let (e, text) = err("mcap_ros2_lz4", &l);
    assert!(
        matches!(e, Error::Schema { ref topic, ref schema, .. }
            if topic == "/task/instruction" && schema == "std_msgs/msg/String"),
        "{text}"
    );
    assert!(text.contains("CompressedImage"), "{text}");
}

#[test]
fn a_wrong_dimension_names_file_topic_and_field() {
    let (_, e) = err("bad_dimension", &layout(by_topic(), false));
    assert!(
        e.contains(&format!("topic `{STATE}` field `position`"))
            && e.contains("2 values, the topic's first message had 3"),
        "{e}"
    );
    let (_, e) = err(
        "bad_image",
        &layout(by_topic(), false).with_cameras(vec![CameraTopic::new("front", RAW)]),
    );
    assert!(
        e.contains(&format!("topic `{RAW}` field `data`"))
            && e.contains("528 bytes, expected height x step = 12 x 48 = 576"),
        "{e}"
    );
}

#[test]
fn a_missing_camera_topic_lists_what_the_file_has() {
    let l = layout(by_topic(), false).with_cameras(vec![CameraTopic::new("side", "/camera/side")]);
    let (e, _) = err("mcap_ros2_lz4", &l);
    match e {
        Error::MissingTopic { topic, present, .. } => {
            assert_eq!(topic, "/camera/side");
            assert!(present.contains(&STATE.to_string()));
        }
        other => panic!("expected MissingTopic, got {other}"),
    }
}

#[test]
fn truncated_external_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["rosbags_zstd", "mcap_ros2_lz4", "rosbags_plain"] {
        let bytes = std::fs::read(fixtures().join(format!("{name}.mcap"))).unwrap();
        for cut in [
            bytes.len() - 5,
            bytes.len() * 2 / 3,
            bytes.len() / 2,
            100,
            10,
        ] {
            let short = dir.path().join(format!("{name}_cut{cut}.mcap"));
            std::fs::write(&short, &bytes[..cut]).unwrap();
            let e = read_recording(&short, &layout(by_topic(), false)).unwrap_err();
            assert!(matches!(e, Error::Mcap { .. }), "{name} cut at {cut}: {e}");
            assert!(
                e.to_string().contains(&format!("{name}_cut{cut}.mcap")),
                "{e}"
            );
        }
    }
}

/// Flipping bytes anywhere in an uncompressed file (record lengths, CDR payloads, pixels,
/// PNG and JPEG streams) gives an error or an episode, never a panic.
#[test]
fn corrupted_bytes_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixtures().join("rosbags_plain.mcap")).unwrap();
    let path = dir.path().join("corrupt.mcap");
    let l = layout(by_topic(), true);
    let mut errors = 0;
    // A fixed stride through the file: about 700 positions.
    for pos in (0..bytes.len()).step_by(31) {
        for value in [0x00, 0xff] {
            let mut b = bytes.clone();
            b[pos] = value;
            std::fs::write(&path, &b).unwrap();
            let outcome = std::panic::catch_unwind(|| read_recording(&path, &l));
            match outcome {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => {
                    assert!(e.to_string().contains("corrupt.mcap"), "{e}");
                    errors += 1;
                }
                Err(_) => panic!("reader panicked with byte {pos} set to {value:#04x}"),
            }
        }
    }
    assert!(errors > 0);
}

/// Makes the fixtures again with the independent writers (the venv of scripts/mcap-env.sh,
/// created on first use) and checks the new files as the checked-in ones: the script that made
/// them still makes files the reader decodes to the values written.
#[test]
fn regenerated_recordings_read_the_same() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let env = Command::new("bash")
        .arg(root.join("scripts/mcap-env.sh"))
        .output()
        .unwrap();
    assert!(
        env.status.success(),
        "scripts/mcap-env.sh failed: {}",
        String::from_utf8_lossy(&env.stderr)
    );
    let python = String::from_utf8(env.stdout).unwrap().trim().to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(&python)
        .arg(root.join("scripts/python/write_mcap_fixtures.py"))
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "write_mcap_fixtures.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for entry in std::fs::read_dir(fixtures()).unwrap() {
        let name = entry.unwrap().file_name();
        if Path::new(&name).extension().is_some_and(|e| e == "json") {
            let want = std::fs::read_to_string(fixtures().join(&name)).unwrap();
            let got = std::fs::read_to_string(dir.path().join(&name)).unwrap();
            assert!(want == got, "{name:?} differs from the checked-in fixture");
        }
    }
    check_good_files(dir.path());
}
