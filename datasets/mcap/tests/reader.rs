#![allow(clippy::unwrap_used)]
//! The MCAP reader on hand-built recordings: resampling against analytic signals, fleet
//! streaming with tasks by instruction, and every malformed-input error naming file, topic
//! and field.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use stellar_data::EpisodeSource;
use stellar_mcap::{
    Error, InstructionSource, McapSource, RecordingLayout, RecordingLimits, read_recording,
    read_recording_with,
};
use stellar_ros2::{JOINT_STATE_DEFINITION, encode_joint_state};

const MS: u64 = 1_000_000;
/// Recordings start at an arbitrary wall-clock time; episodes are timed from their start.
const T0: u64 = 5_000 * MS;

/// A recording being written.
struct Rec {
    w: mcap::Writer<BufWriter<File>>,
    schemas: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, u16>,
    seq: u32,
}

impl Rec {
    fn create(path: &Path) -> Self {
        let mut w = mcap::Writer::new(BufWriter::new(File::create(path).unwrap())).unwrap();
        let mut schemas = BTreeMap::new();
        for (name, def) in [
            ("sensor_msgs/msg/JointState", JOINT_STATE_DEFINITION),
            ("std_msgs/msg/String", "string data\n"),
            ("geometry_msgs/msg/Twist", "float64 x\n"),
        ] {
            schemas.insert(name, w.add_schema(name, "ros2msg", def.as_bytes()).unwrap());
        }
        Self {
            w,
            schemas,
            channels: BTreeMap::new(),
            seq: 0,
        }
    }

    fn raw(&mut self, schema: &'static str, topic: &str, t: u64, data: &[u8]) {
        let schema_id = self.schemas[schema];
        let w = &mut self.w;
        let id = *self.channels.entry(topic.to_string()).or_insert_with(|| {
            w.add_channel(schema_id, topic, "cdr", &BTreeMap::new())
                .unwrap()
        });
        let header = MessageHeader {
            channel_id: id,
            sequence: self.seq,
            log_time: t,
            publish_time: t,
        };
        self.seq += 1;
        self.w.write_to_known_channel(&header, data).unwrap();
    }

    fn joints(&mut self, topic: &str, t: u64, names: &[&str], pos: &[f64]) {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        self.raw(
            "sensor_msgs/msg/JointState",
            topic,
            t,
            &encode_joint_state(t, "", &names, pos),
        );
    }

    fn text(&mut self, topic: &str, t: u64, s: &str) {
        let mut b = vec![0, 1, 0, 0];
        b.extend((s.len() as u32 + 1).to_le_bytes());
        b.extend(s.as_bytes());
        b.push(0);
        self.raw("std_msgs/msg/String", topic, t, &b);
    }

    fn task(&mut self, instruction: &str) {
        self.w
            .write_metadata(&Metadata {
                name: "task".into(),
                metadata: BTreeMap::from([
                    ("instruction".to_string(), instruction.to_string()),
                    ("success".to_string(), "true".to_string()),
                ]),
            })
            .unwrap();
    }

    fn finish(mut self) {
        self.w.finish().unwrap();
    }
}

fn layout(instruction: InstructionSource) -> RecordingLayout {
    RecordingLayout {
        state_topics: vec!["/s".into()],
        action_topics: vec!["/a".into()],
        instruction,
        rate_hz: 20.0,
        cameras: Vec::new(),
    }
}

fn by_topic() -> InstructionSource {
    InstructionSource::Topic("/task".into())
}

fn by_metadata() -> InstructionSource {
    InstructionSource::Metadata {
        name: "task".into(),
        key: "instruction".into(),
    }
}

/// State every 30 ms up to 990 ms: `[t, 2t + 1]` (t in s); commands at 10 Hz up to 1 s: `[k]`.
fn write_signals(path: &Path, instruction: Option<&str>) {
    let mut r = Rec::create(path);
    if let Some(i) = instruction {
        r.text("/task", T0, i);
    }
    for k in 0..=10u64 {
        r.joints("/a", T0 + k * 100 * MS, &["cmd"], &[k as f64]);
    }
    for k in 0..=33u64 {
        let t = (k * 30) as f64 / 1000.0;
        r.joints("/s", T0 + k * 30 * MS, &["j1", "j2"], &[t, 2.0 * t + 1.0]);
    }
    r.finish();
}

#[test]
fn state_is_interpolated_and_commands_are_held_on_the_rate_grid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    write_signals(&path, Some("Open the drawer."));
    let rec = read_recording(&path, &layout(by_topic())).unwrap();
    assert_eq!(rec.instruction, "Open the drawer.");
    assert_eq!(rec.state_names, ["j1", "j2"]);
    assert_eq!(rec.action_names, ["cmd"]);
    // Overlap 0..990 ms at 20 Hz: 0, 50, ..., 950 ms.
    assert_eq!(rec.frames.len(), 20);
    for (k, f) in rec.frames.iter().enumerate() {
        let t = k as f64 * 0.05;
        assert!((f64::from(f.timestamp) - t).abs() < 1e-6);
        // Most grid points fall between two state samples: linear interpolation of a line.
        assert!(
            (f64::from(f.state[0]) - t).abs() < 1e-6,
            "frame {k}: {:?}",
            f.state
        );
        assert!((f64::from(f.state[1]) - (2.0 * t + 1.0)).abs() < 1e-6);
        // The command in force: the last one at or before t.
        assert_eq!(f.action, vec![(k / 2) as f32], "frame {k}");
    }
    let ep = rec.into_episode(
        3,
        stellar_data::Task {
            index: 0,
            instruction: "Open the drawer.".into(),
            name: None,
        },
    );
    ep.validate().unwrap();
    assert_eq!(ep.index, 3);
    assert!(ep.metadata["source"].as_str().unwrap().ends_with("ep.mcap"));
}

#[test]
fn fleet_directory_streams_episodes_numbering_tasks_by_instruction() {
    let dir = tempfile::tempdir().unwrap();
    for (file, task) in [
        ("a.mcap", "Fold the towel."),
        ("b.mcap", "Open the drawer."),
        ("c.mcap", "Fold the towel."),
    ] {
        let mut r = Rec::create(&dir.path().join(file));
        r.task(task);
        for k in 0..5u64 {
            r.joints("/s", k * 50 * MS, &["j1"], &[k as f64]);
            r.joints("/a", k * 50 * MS, &["cmd"], &[-(k as f64)]);
        }
        r.finish();
    }
    std::fs::write(dir.path().join("notes.txt"), "not a recording").unwrap();
    let mut src = McapSource::open_dir(dir.path(), layout(by_metadata())).unwrap();
    assert_eq!(src.spec().fps, 20.0);
    assert_eq!(
        src.spec().feature("action").unwrap().names.as_deref(),
        Some(&["cmd".to_string()][..])
    );
    let episodes: Vec<_> = src.by_ref().map(|e| e.unwrap()).collect();
    let tasks: Vec<usize> = episodes.iter().map(|e| e.task.index).collect();
    assert_eq!(tasks, [0, 1, 0]);
    assert_eq!(
        episodes.iter().map(|e| e.index).collect::<Vec<_>>(),
        [0, 1, 2]
    );
    assert!(
        episodes
            .iter()
            .all(|e| e.success == Some(true) && e.len() == 5)
    );
    assert_eq!(episodes[1].frames[4].action, vec![-4.0]);
    assert_eq!(src.spec().tasks.len(), 2);
    assert_eq!(src.spec().num_frames, 15);
}

fn err_of(path: &Path, l: RecordingLayout) -> String {
    let e = read_recording(path, &l).unwrap_err().to_string();
    assert!(
        e.contains(&path.display().to_string()),
        "error does not name the file: {e}"
    );
    e
}

fn tmp(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(name);
    (dir, p)
}

#[test]
fn nan_position_names_file_topic_and_joint() {
    let (_d, path) = tmp("nan.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", 0, "x");
    r.joints("/a", 0, &["cmd"], &[0.0]);
    r.joints("/s", 0, &["j1", "j2"], &[0.0, f64::NAN]);
    r.finish();
    let e = err_of(&path, layout(by_topic()));
    assert!(
        e.contains("topic `/s`") && e.contains("position[1] (j2)") && e.contains("NaN"),
        "{e}"
    );
}

#[test]
fn unknown_schema_names_topic_and_schema() {
    let (_d, path) = tmp("schema.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", 0, "x");
    r.joints("/s", 0, &["j1"], &[0.0]);
    r.raw(
        "geometry_msgs/msg/Twist",
        "/a",
        0,
        &[0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
    );
    r.finish();
    let e = err_of(&path, layout(by_topic()));
    assert!(
        e.contains("topic `/a`") && e.contains("geometry_msgs/msg/Twist"),
        "{e}"
    );
}

#[test]
fn missing_topic_lists_what_the_file_has() {
    let (_d, path) = tmp("missing.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", 0, "x");
    r.joints("/s", 0, &["j1"], &[0.0]);
    r.joints("/other", 0, &["j1"], &[0.0]);
    r.finish();
    let e = read_recording(&path, &layout(by_topic())).unwrap_err();
    match &e {
        Error::MissingTopic { topic, present, .. } => {
            assert_eq!(topic, "/a");
            assert_eq!(present, &["/other", "/s", "/task"]);
        }
        other => panic!("expected MissingTopic, got {other}"),
    }
}

#[test]
fn missing_instruction_is_an_error_naming_the_metadata_field() {
    let (_d, path) = tmp("noinstr.mcap");
    write_signals(&path, None);
    let e = err_of(&path, layout(by_metadata()));
    assert!(
        e.contains("metadata:task") && e.contains("instruction"),
        "{e}"
    );
    let e = err_of(&path, layout(by_topic()));
    assert!(e.contains("/task"), "{e}");
}

#[test]
fn truncated_and_garbage_files_name_the_file() {
    let (d, path) = tmp("ep.mcap");
    write_signals(&path, Some("x"));
    let bytes = std::fs::read(&path).unwrap();
    let short = d.path().join("short.mcap");
    std::fs::write(&short, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = read_recording(&short, &layout(by_topic())).unwrap_err();
    assert!(matches!(e, Error::Mcap { .. }), "{e}");
    assert!(e.to_string().contains("short.mcap"));
    let junk = d.path().join("junk.mcap");
    std::fs::write(&junk, b"definitely not mcap").unwrap();
    assert!(matches!(
        read_recording(&junk, &layout(by_topic())),
        Err(Error::Mcap { .. })
    ));
    let absent = d.path().join("absent.mcap");
    assert!(matches!(
        read_recording(&absent, &layout(by_topic())),
        Err(Error::Io { .. })
    ));
}

#[test]
fn state_and_actions_that_never_overlap_are_an_error() {
    let (_d, path) = tmp("apart.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", 0, "x");
    r.joints("/s", 0, &["j1"], &[0.0]);
    r.joints("/s", 10 * MS, &["j1"], &[0.0]);
    r.joints("/a", 500 * MS, &["cmd"], &[0.0]);
    r.finish();
    let e = err_of(&path, layout(by_topic()));
    assert!(e.contains("do not overlap"), "{e}");
}

#[test]
fn changing_joint_names_within_a_topic_is_an_error() {
    let (_d, path) = tmp("names.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", 0, "x");
    r.joints("/a", 0, &["cmd"], &[0.0]);
    r.joints("/s", 0, &["j1"], &[0.0]);
    r.joints("/s", MS, &["j9"], &[0.0]);
    r.finish();
    let e = err_of(&path, layout(by_topic()));
    assert!(e.contains("field `name`") && e.contains("j9"), "{e}");
}

/// The limit a recording is refused for, checking that the error names the file and the limit.
fn limit_of(path: &Path, limits: &RecordingLimits) -> (&'static str, String) {
    match read_recording_with(path, &layout(by_topic()), limits) {
        Err(e @ Error::Limit { limit, .. }) => {
            let text = e.to_string();
            assert!(
                text.contains(&path.display().to_string()) && text.contains(limit),
                "{text}"
            );
            (limit, text)
        }
        other => panic!("expected a limit error, got {other:?}"),
    }
}

/// State and commands at `times` (ns), one joint each.
fn write_times(path: &Path, times: &[u64]) {
    let mut r = Rec::create(path);
    r.text("/task", times[0], "Open the drawer.");
    for (k, &t) in times.iter().enumerate() {
        r.joints("/s", t, &["j1"], &[k as f64]);
        r.joints("/a", t, &["cmd"], &[k as f64]);
    }
    r.finish();
}

/// Now, as a robot's wall clock has it (2023-11-14).
const NOW: u64 = 1_700_000_000_000_000_000;

#[test]
fn a_clock_jump_from_1970_is_refused_before_the_grid_is_built() {
    // The 20 KB upload: each topic's first sample at 1970, the rest now. Resampled it
    // would be a 408 GB grid; it is refused for its gap, naming the topic and the log times.
    let (_d, path) = tmp("jump.mcap");
    let mut times = vec![0];
    times.extend((0..200).map(|k| NOW + k * 50 * MS));
    write_times(&path, &times);
    let (limit, text) = limit_of(&path, &RecordingLimits::default());
    assert_eq!(limit, "max_gap_ns", "{text}");
    assert!(
        text.contains("between samples 0 and 1") && text.contains(&format!("{NOW} ns")),
        "{text}"
    );
    // Two samples a topic, 1970 and now (no median gap to exceed): without the absolute gap
    // limit the duration refuses it; without that, the frame count; all before allocating.
    write_times(&path, &[0, NOW]);
    let mut limits = RecordingLimits {
        max_gap_ns: u64::MAX,
        ..RecordingLimits::default()
    };
    assert_eq!(limit_of(&path, &limits).0, "max_duration_ns");
    limits.max_duration_ns = u64::MAX;
    assert_eq!(limit_of(&path, &limits).0, "max_frames");
}

#[test]
fn forty_samples_over_an_hour_are_refused() {
    // 40 samples spread over an hour became 108,001 interpolated frames at 30 Hz.
    let (_d, path) = tmp("sparse.mcap");
    let times: Vec<u64> = (0..40).map(|k| T0 + k * 90_000 * MS).collect();
    write_times(&path, &times);
    let (limit, text) = limit_of(&path, &RecordingLimits::default());
    assert_eq!(limit, "max_gap_ns", "{text}");
    assert!(
        text.contains("topic `/a`") || text.contains("topic `/s`"),
        "{text}"
    );
}

#[test]
fn a_gap_of_ten_median_periods_is_refused_under_a_second() {
    let (_d, path) = tmp("holed.mcap");
    // 100 Hz for a second, with 150 ms missing after sample 49.
    let times: Vec<u64> = (0..100u64)
        .map(|k| T0 + k * 10 * MS + if k >= 50 { 140 * MS } else { 0 })
        .collect();
    write_times(&path, &times);
    let (limit, text) = limit_of(&path, &RecordingLimits::default());
    assert_eq!(limit, "max_gap_periods", "{text}");
    assert!(text.contains("between samples 49 and 50"), "{text}");
    // Nine periods missing is not a gap.
    let times: Vec<u64> = (0..100u64)
        .map(|k| T0 + k * 10 * MS + if k >= 50 { 90 * MS } else { 0 })
        .collect();
    write_times(&path, &times);
    assert!(read_recording(&path, &layout(by_topic())).is_ok());
}

#[test]
fn a_clock_going_backwards_is_refused() {
    let (_d, path) = tmp("backwards.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", T0, "Open the drawer.");
    for t in [T0, T0 + 10 * MS, T0 + 20 * MS, T0 + 5 * MS, T0 + 30 * MS] {
        r.joints("/s", t, &["j1"], &[0.0]);
        r.joints("/a", t, &["cmd"], &[0.0]);
    }
    r.finish();
    let (limit, text) = limit_of(&path, &RecordingLimits::default());
    assert_eq!(limit, "monotonic_clock", "{text}");
    assert!(text.contains("went back 0.015 s"), "{text}");
}

#[test]
fn frames_values_topics_joints_and_records_are_bounded() {
    let (_d, path) = tmp("ep.mcap");
    write_signals(&path, Some("Open the drawer."));
    // The file as it is reads (20 frames, 3 values each, 3 topics, 2 joints).
    let defaults = RecordingLimits::default();
    assert_eq!(
        read_recording_with(&path, &layout(by_topic()), &defaults)
            .unwrap()
            .frames
            .len(),
        20
    );
    for (limits, expected) in [
        (
            RecordingLimits {
                max_frames: 19,
                ..defaults.clone()
            },
            "max_frames",
        ),
        (
            RecordingLimits {
                max_grid_values: 59,
                ..defaults.clone()
            },
            "max_grid_values",
        ),
        (
            RecordingLimits {
                max_topics: 2,
                ..defaults.clone()
            },
            "max_topics",
        ),
        (
            RecordingLimits {
                max_joints: 1,
                ..defaults.clone()
            },
            "max_joints",
        ),
        (
            RecordingLimits {
                max_record_bytes: 40,
                ..defaults.clone()
            },
            "max_record_bytes",
        ),
        (
            RecordingLimits {
                max_duration_ns: 900 * MS,
                ..defaults.clone()
            },
            "max_duration_ns",
        ),
    ] {
        assert_eq!(limit_of(&path, &limits).0, expected);
    }
}

#[test]
fn a_record_claiming_a_huge_length_is_refused_without_allocating_it() {
    // The magic, then a record header claiming 1 TiB: the reader must not size a buffer by it.
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.push(0x05);
    bytes.extend((1u64 << 40).to_le_bytes());
    bytes.extend([0; 64]);
    let e = stellar_mcap::read_recording_bytes(Path::new("huge.mcap"), &bytes, &layout(by_topic()))
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::Limit {
                limit: "max_record_bytes",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn a_small_compressed_file_cannot_expand_past_the_decompressed_limit() {
    let (_d, path) = tmp("bomb.mcap");
    let mut r = Rec::create(&path);
    r.text("/task", T0, "Open the drawer.");
    // 3,000 messages of 100 joints, all zero: 5 MB of records, which zstd makes a few dozen
    // kilobytes.
    let names: Vec<String> = (0..100).map(|j| format!("joint{j}")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    for k in 0..3_000u64 {
        r.joints("/s", T0 + k * MS, &names, &[0.0; 100]);
        r.joints("/a", T0 + k * MS, &["cmd"], &[0.0]);
    }
    r.finish();
    let size = std::fs::metadata(&path).unwrap().len();
    let limits = RecordingLimits {
        max_decompressed_bytes: 1_000_000,
        ..RecordingLimits::default()
    };
    assert!(size < limits.max_decompressed_bytes / 4, "{size} bytes");
    let (limit, text) = limit_of(&path, &limits);
    assert_eq!(limit, "max_decompressed_bytes", "{text}");
    // A file larger than the limit is refused before it is read.
    let limits = RecordingLimits {
        max_decompressed_bytes: size - 1,
        ..RecordingLimits::default()
    };
    let (_, text) = limit_of(&path, &limits);
    assert!(
        text.contains(&format!("the file is {size} bytes")),
        "{text}"
    );
}

#[test]
fn instructions_are_bounded_and_one_printable_line() {
    let (_d, path) = tmp("task.mcap");
    let long = "a".repeat(513);
    write_signals(&path, Some(&long));
    let (limit, text) = limit_of(&path, &RecordingLimits::default());
    assert_eq!(limit, "max_instruction_chars", "{text}");
    assert!(
        text.contains("513 characters") && !text.contains(&long),
        "{text}"
    );
    // 512 characters (multi-byte ones count once) pass.
    let fits = "é".repeat(512);
    write_signals(&path, Some(&fits));
    assert_eq!(
        read_recording(&path, &layout(by_topic()))
            .unwrap()
            .instruction,
        fits
    );
    for bad in [
        "Open\nthe drawer.",
        "Open the drawer.\u{1b}[2J",
        "tab\there",
    ] {
        write_signals(&path, Some(bad));
        let e = err_of(&path, layout(by_topic()));
        assert!(e.contains("control character"), "{e}");
    }
}

#[test]
fn metadata_records_are_bounded() {
    let (_d, path) = tmp("meta.mcap");
    let mut r = Rec::create(&path);
    r.task("Open the drawer.");
    r.w.write_metadata(&Metadata {
        name: "notes".into(),
        metadata: BTreeMap::from([("text".to_string(), "x".repeat(70_000))]),
    })
    .unwrap();
    for k in 0..5u64 {
        r.joints("/s", T0 + k * 50 * MS, &["j1"], &[0.0]);
        r.joints("/a", T0 + k * 50 * MS, &["cmd"], &[0.0]);
    }
    r.finish();
    let e = read_recording_with(&path, &layout(by_metadata()), &RecordingLimits::default())
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::Limit {
                limit: "max_metadata_bytes",
                ..
            }
        ),
        "{e}"
    );
    let roomy = RecordingLimits {
        max_metadata_bytes: 100_000,
        ..RecordingLimits::default()
    };
    let rec = read_recording_with(&path, &layout(by_metadata()), &roomy).unwrap();
    assert_eq!(rec.metadata["notes"]["text"].len(), 70_000);
}

#[test]
fn mutated_compressed_recordings_are_errors_never_panics_or_huge_allocations() {
    // Every 5th byte of a zstd-chunked recording set to 0x00, 0x7f and 0xff: lengths, log
    // times, counts and compressed data all get hit. A panic fails the test; an allocation
    // sized from a corrupt field would abort the process.
    let (_d, path) = tmp("ep.mcap");
    write_signals(&path, Some("Open the drawer."));
    let bytes = std::fs::read(&path).unwrap();
    let l = layout(by_topic());
    let (mut ok, mut errors) = (0, 0);
    for pos in (0..bytes.len()).step_by(5) {
        for value in [0x00, 0x7f, 0xff] {
            let mut b = bytes.clone();
            b[pos] = value;
            let outcome = std::panic::catch_unwind(|| {
                stellar_mcap::read_recording_bytes(Path::new("mutated.mcap"), &b, &l)
            });
            match outcome {
                Ok(Ok(_)) => ok += 1,
                Ok(Err(e)) => {
                    assert!(e.to_string().contains("mutated.mcap"), "{e}");
                    errors += 1;
                }
                Err(_) => panic!("reader panicked with byte {pos} set to {value:#04x}"),
            }
        }
    }
    assert!(errors > 0 && ok > 0, "{ok} read, {errors} refused");
}
