//! Reading one MCAP recording of a robot episode: JointState state and command topics,
//! the instruction, resampled to the layout's rate.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use mcap::records::{Record, op};
use stellar_data::{Episode, Frame, Image, Task};
use stellar_ros2::{
    COMPRESSED_IMAGE_SCHEMA, CompressedImage, DecodeError, IMAGE_SCHEMA, Message,
    decode_joint_state, decode_string,
};

use crate::camera::{decode_compressed, decode_raw, resize_box};
use crate::error::{Error, Result};
use crate::layout::{CameraTopic, InstructionSource, RecordingLayout};
use crate::limits::{RecordingLimits, secs};
use crate::resample::{GapLimit, Series, grid, grid_len, hold, hold_index, linear, long_gap};

pub use stellar_ros2::{JOINT_STATE_SCHEMA, STRING_SCHEMA};

/// One recording read and resampled: frames plus what the episode needs around them.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// The file read.
    pub path: PathBuf,
    /// The language instruction.
    pub instruction: String,
    /// Joint names of the state vector, in order (from the JointState `name` fields).
    pub state_names: Vec<String>,
    /// Joint names of the action vector, in order.
    pub action_names: Vec<String>,
    /// Resampled frames, with the layout's cameras' images (none when it names no camera).
    pub frames: Vec<Frame>,
    /// Every metadata record of the file, by record name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// `success` from the instruction's metadata record (`true` / `false`), when present.
    pub success: Option<bool>,
}

impl Recording {
    /// The recording as a stellar-data episode with the given episode index and task.
    pub fn into_episode(self, index: usize, task: Task) -> Episode {
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "source".to_string(),
            serde_json::Value::String(self.path.display().to_string()),
        );
        metadata.insert(
            "state_names".to_string(),
            serde_json::json!(self.state_names),
        );
        metadata.insert(
            "action_names".to_string(),
            serde_json::json!(self.action_names),
        );
        metadata.insert(
            "mcap_metadata".to_string(),
            serde_json::json!(self.metadata),
        );
        Episode {
            index,
            task,
            frames: self.frames,
            success: self.success,
            metadata,
        }
    }
}

/// One joint topic's samples as read.
#[derive(Default)]
struct Stream {
    names: Option<Vec<String>>,
    samples: Vec<(u64, Vec<f64>)>,
}

/// One camera's frames as read: `(log time, image after any resize)`, and the size of its
/// first frame as sent (every later frame must match it).
#[derive(Default)]
struct CameraStream {
    sent_shape: Option<[usize; 3]>,
    frames: Vec<(u64, Image)>,
}

/// Schema names a camera topic may have, for the error message.
const CAMERA_SCHEMAS: &str = "sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage";

/// Reads `path` under `layout` with the default [`RecordingLimits`]. Errors name the file, and
/// for bad data the topic and field.
pub fn read_recording(path: &Path, layout: &RecordingLayout) -> Result<Recording> {
    read_recording_with(path, layout, &RecordingLimits::default())
}

/// Reads `path` under `layout`, refusing a recording over `limits` before allocating for it.
pub fn read_recording_with(
    path: &Path,
    layout: &RecordingLayout,
    limits: &RecordingLimits,
) -> Result<Recording> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    // A file larger than every record it may hold cannot pass: refuse it before reading it in.
    let size = std::fs::metadata(path).map_err(io)?.len();
    if size > limits.max_decompressed_bytes {
        return Err(limit(
            path,
            "max_decompressed_bytes",
            format!(
                "the file is {size} bytes, more than the {} its records may hold",
                limits.max_decompressed_bytes
            ),
        ));
    }
    let bytes = std::fs::read(path).map_err(io)?;
    read_recording_bytes_with(path, &bytes, layout, limits)
}

/// Reads a recording already in memory (an upload before it is stored, say) with the default
/// [`RecordingLimits`]; `path` is the name errors and the episode's `source` give it.
pub fn read_recording_bytes(
    path: &Path,
    bytes: &[u8],
    layout: &RecordingLayout,
) -> Result<Recording> {
    read_recording_bytes_with(path, bytes, layout, &RecordingLimits::default())
}

/// Reads a recording already in memory under `limits`; `path` is the name errors and the
/// episode's `source` give it.
pub fn read_recording_bytes_with(
    path: &Path,
    bytes: &[u8],
    layout: &RecordingLayout,
    limits: &RecordingLimits,
) -> Result<Recording> {
    layout.validate()?;
    let mut collector = Collector::new(path, layout, limits);
    scan(path, bytes, limits, &mut collector)?;
    collector.finish()
}

/// An error naming the limit a recording exceeds.
fn limit(path: &Path, limit: &'static str, message: String) -> Error {
    Error::Limit {
        path: path.to_path_buf(),
        limit,
        message,
    }
}

/// A channel as its record declares it: what the reader needs of it.
struct ChannelInfo {
    topic: String,
    /// The schema's name (empty for schema id 0).
    schema: String,
    message_encoding: String,
}

/// Walks every record of the file once (chunks decompressed record by record, never more than
/// `max_record_bytes` at a time) and hands the data section's messages and metadata records to
/// `collector`. The summary section is read to its end (the file must be complete) but not
/// used.
fn scan(
    path: &Path,
    bytes: &[u8],
    limits: &RecordingLimits,
    collector: &mut Collector<'_>,
) -> Result<()> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mcap_err = |source| Error::Mcap {
        path: path.to_path_buf(),
        source,
    };
    // The record length limit is what keeps a record header claiming 2^60 bytes (in the file
    // or inside a compressed chunk) from sizing a buffer: the reader refuses it first.
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(limits.max_record_bytes)
            .with_validate_chunk_crcs(true),
    );
    let mut rest = bytes;
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, ChannelInfo> = HashMap::new();
    let mut in_data_section = true;
    let mut record_bytes: u64 = 0;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(mcap::McapError::RecordTooLarge { opcode, len }) => {
                return Err(limit(
                    path,
                    "max_record_bytes",
                    format!(
                        "a record (opcode {opcode:#04x}) of {len} bytes, more than {}",
                        limits.max_record_bytes
                    ),
                ));
            }
            Err(mcap::McapError::ChunkTooLarge(len)) => {
                return Err(limit(
                    path,
                    "max_record_bytes",
                    format!(
                        "a chunk of {len} bytes, more than {}",
                        limits.max_record_bytes
                    ),
                ));
            }
            Err(e) => return Err(mcap_err(e)),
        };
        // Counts what decompression produced, so a small compressed file cannot expand into
        // gigabytes of messages.
        record_bytes = record_bytes.saturating_add(data.len() as u64 + 9);
        if record_bytes > limits.max_decompressed_bytes {
            return Err(limit(
                path,
                "max_decompressed_bytes",
                format!(
                    "the records hold more than {} bytes once decompressed",
                    limits.max_decompressed_bytes
                ),
            ));
        }
        if !in_data_section {
            continue;
        }
        match opcode {
            op::DATA_END => in_data_section = false,
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => {
                match mcap::parse_record(opcode, data).map_err(mcap_err)? {
                    Record::Schema { header, .. } => {
                        if header.id == 0 {
                            return Err(mcap_err(mcap::McapError::InvalidSchemaId));
                        }
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(ch) => {
                        let schema = if ch.schema_id == 0 {
                            String::new()
                        } else {
                            schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
                                Error::Recording {
                                    path: path.to_path_buf(),
                                    message: format!(
                                        "channel `{}` refers to schema {}, which no schema record defines",
                                        ch.topic, ch.schema_id
                                    ),
                                }
                            })?
                        };
                        if !channels.contains_key(&ch.id) && channels.len() >= limits.max_topics {
                            return Err(limit(
                                path,
                                "max_topics",
                                format!("more than {} channels", limits.max_topics),
                            ));
                        }
                        channels.insert(
                            ch.id,
                            ChannelInfo {
                                topic: ch.topic,
                                schema,
                                message_encoding: ch.message_encoding,
                            },
                        );
                    }
                    Record::Message { header, data } => {
                        let channel = channels.get(&header.channel_id).ok_or_else(|| {
                            Error::Recording {
                                path: path.to_path_buf(),
                                message: format!(
                                    "a message (log time {} ns) on channel {}, which no channel record defines",
                                    header.log_time, header.channel_id
                                ),
                            }
                        })?;
                        collector.message(channel, header.log_time, &data)?;
                    }
                    Record::Metadata(m) => collector.metadata(m.name, m.metadata)?,
                    _ => {}
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// What the reader gathers from the file's messages and metadata, checking each against the
/// limits as it arrives.
struct Collector<'a> {
    path: &'a Path,
    layout: &'a RecordingLayout,
    limits: &'a RecordingLimits,
    joint_topics: BTreeSet<&'a str>,
    instruction_topic: Option<&'a str>,
    cameras: BTreeMap<&'a str, &'a CameraTopic>,
    camera_streams: BTreeMap<&'a str, CameraStream>,
    streams: BTreeMap<String, Stream>,
    present: BTreeSet<String>,
    topic_instruction: Option<(u64, String)>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    metadata_bytes: usize,
    image_bytes: u64,
}

impl<'a> Collector<'a> {
    fn new(path: &'a Path, layout: &'a RecordingLayout, limits: &'a RecordingLimits) -> Self {
        Self {
            path,
            layout,
            limits,
            joint_topics: layout
                .state_topics
                .iter()
                .chain(&layout.action_topics)
                .map(String::as_str)
                .collect(),
            instruction_topic: match &layout.instruction {
                InstructionSource::Topic(t) => Some(t.as_str()),
                InstructionSource::Metadata { .. } => None,
            },
            cameras: layout
                .cameras
                .iter()
                .map(|c| (c.topic.as_str(), c))
                .collect(),
            camera_streams: BTreeMap::new(),
            streams: BTreeMap::new(),
            present: BTreeSet::new(),
            topic_instruction: None,
            metadata: BTreeMap::new(),
            metadata_bytes: 0,
            image_bytes: 0,
        }
    }

    /// One metadata record, counted against `max_metadata_bytes`. The instruction's record
    /// has its instruction's length checked first, so that a long task is refused as one.
    fn metadata(&mut self, name: String, record: BTreeMap<String, String>) -> Result<()> {
        if let InstructionSource::Metadata { name: n, key } = &self.layout.instruction
            && *n == name
            && let Some(text) = record.get(key)
        {
            self.check_instruction_len(text, &format!("metadata:{name}"), key)?;
        }
        let size = name.len() + record.iter().map(|(k, v)| k.len() + v.len()).sum::<usize>();
        self.metadata_bytes = self.metadata_bytes.saturating_add(size);
        if self.metadata_bytes > self.limits.max_metadata_bytes {
            return Err(limit(
                self.path,
                "max_metadata_bytes",
                format!(
                    "the metadata records hold more than {} bytes (at record `{}`)",
                    self.limits.max_metadata_bytes,
                    truncated(&name, 64)
                ),
            ));
        }
        self.metadata.insert(name, record);
        Ok(())
    }

    /// One message of the data section.
    fn message(&mut self, channel: &ChannelInfo, log_time: u64, data: &[u8]) -> Result<()> {
        let path = self.path;
        let topic = channel.topic.as_str();
        if !self.present.contains(topic) {
            self.present.insert(topic.to_string());
        }
        let field_err = |e: DecodeError| Error::Field {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            field: e.field,
            message: format!("{} (message at log time {log_time} ns)", e.message),
        };
        if let Some(&camera) = self.cameras.get(topic) {
            let stream = self
                .camera_streams
                .entry(camera.topic.as_str())
                .or_default();
            check_order(path, topic, stream.frames.last().map(|f| f.0), log_time)?;
            let added = read_camera_frame(path, channel, log_time, data, camera, stream)?;
            self.image_bytes = self.image_bytes.saturating_add(added);
            if self.image_bytes > self.limits.max_image_bytes {
                return Err(limit(
                    path,
                    "max_image_bytes",
                    format!(
                        "the decoded camera frames hold more than {} bytes (topic `{topic}`, at log time {log_time} ns)",
                        self.limits.max_image_bytes
                    ),
                ));
            }
        } else if Some(topic) == self.instruction_topic {
            check_schema(path, channel, STRING_SCHEMA)?;
            let text = decode_string(data).map_err(field_err)?;
            if self
                .topic_instruction
                .as_ref()
                .is_none_or(|(t, _)| log_time < *t)
            {
                self.topic_instruction = Some((log_time, text));
            }
        } else if self.joint_topics.contains(topic) {
            check_schema(path, channel, JOINT_STATE_SCHEMA)?;
            let msg = decode_joint_state(data).map_err(field_err)?;
            let stream = self.streams.entry(topic.to_string()).or_default();
            check_order(path, topic, stream.samples.last().map(|s| s.0), log_time)?;
            let bad = |field: String, what: String| Error::Field {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                field,
                message: format!("{what} (message at log time {log_time} ns)"),
            };
            let joints = msg.position.len().max(msg.name.len());
            if joints > self.limits.max_joints {
                return Err(limit(
                    path,
                    "max_joints",
                    format!(
                        "topic `{topic}`: a JointState of {joints} joints, more than {} (message at log time {log_time} ns)",
                        self.limits.max_joints
                    ),
                ));
            }
            if !msg.name.is_empty() && msg.name.len() != msg.position.len() {
                return Err(bad(
                    "position".into(),
                    format!(
                        "{} positions for {} names",
                        msg.position.len(),
                        msg.name.len()
                    ),
                ));
            }
            if let Some(i) = msg.position.iter().position(|v| !v.is_finite()) {
                let joint = msg
                    .name
                    .get(i)
                    .map(|n| format!(" ({n})"))
                    .unwrap_or_default();
                return Err(bad(
                    format!("position[{i}]{joint}"),
                    format!("non-finite value {}", msg.position[i]),
                ));
            }
            if let Some((_, first)) = stream.samples.first()
                && first.len() != msg.position.len()
            {
                return Err(bad(
                    "position".into(),
                    format!(
                        "{} values, the topic's first message had {}",
                        msg.position.len(),
                        first.len()
                    ),
                ));
            }
            let names = if msg.name.is_empty() {
                (0..msg.position.len())
                    .map(|i| format!("{topic}[{i}]"))
                    .collect()
            } else {
                msg.name
            };
            match &stream.names {
                None => stream.names = Some(names),
                Some(first) if *first != names => {
                    return Err(bad(
                        "name".into(),
                        format!(
                            "joint names {names:?} differ from the topic's first message {first:?}"
                        ),
                    ));
                }
                Some(_) => {}
            }
            stream.samples.push((log_time, msg.position));
        }
        Ok(())
    }

    /// Refuses an instruction over `max_instruction_chars` (the message quotes its start only).
    fn check_instruction_len(&self, text: &str, topic: &str, field: &str) -> Result<()> {
        let chars = text.chars().count();
        if chars > self.limits.max_instruction_chars {
            return Err(limit(
                self.path,
                "max_instruction_chars",
                format!(
                    "`{topic}` field `{field}`: the instruction has {chars} characters, more than {} (it begins `{}`)",
                    self.limits.max_instruction_chars,
                    truncated(text, 40)
                ),
            ));
        }
        Ok(())
    }

    /// The instruction and `success`, checked for length and characters.
    fn instruction(&mut self) -> Result<(String, Option<bool>)> {
        let (path, layout) = (self.path, self.layout);
        let (instruction, success, topic, field) = match &layout.instruction {
            InstructionSource::Topic(t) => match self.topic_instruction.take() {
                Some((_, text)) => (text, None, t.clone(), "data".to_string()),
                None => return Err(missing(path, t, &self.present)),
            },
            InstructionSource::Metadata { name, key } => {
                let field = |message: String| Error::Field {
                    path: path.to_path_buf(),
                    topic: format!("metadata:{name}"),
                    field: key.clone(),
                    message,
                };
                let record = self.metadata.get(name).ok_or_else(|| {
                    field(format!(
                        "no metadata record `{name}` (records present: {:?})",
                        self.metadata.keys().collect::<Vec<_>>()
                    ))
                })?;
                let text = record
                    .get(key)
                    .ok_or_else(|| field(format!("record `{name}` has no key `{key}`")))?;
                let success = match record.get("success").map(String::as_str) {
                    None => None,
                    Some("true") => Some(true),
                    Some("false") => Some(false),
                    Some(other) => {
                        return Err(Error::Field {
                            path: path.to_path_buf(),
                            topic: format!("metadata:{name}"),
                            field: "success".into(),
                            message: format!(
                                "expected `true` or `false`, got `{}`",
                                truncated(other, 64)
                            ),
                        });
                    }
                };
                (
                    text.clone(),
                    success,
                    format!("metadata:{name}"),
                    key.clone(),
                )
            }
        };
        self.check_instruction_len(&instruction, &topic, &field)?;
        // Control characters (newlines, escapes, NUL) would break the task table, the reports
        // and any terminal that prints the task.
        if let Some((i, c)) = instruction
            .chars()
            .enumerate()
            .find(|(_, c)| c.is_control())
        {
            return Err(Error::Field {
                path: path.to_path_buf(),
                topic,
                field,
                message: format!(
                    "the instruction has a control character {:?} at character {i}: it must be one line of printable text",
                    c
                ),
            });
        }
        if instruction.trim().is_empty() {
            return Err(Error::Recording {
                path: path.to_path_buf(),
                message: "the instruction is empty".into(),
            });
        }
        Ok((instruction, success))
    }

    /// Checks the timing of every topic the layout uses (gaps, duration, the grid's size), then
    /// resamples.
    fn finish(mut self) -> Result<Recording> {
        let path = self.path;
        let limits = self.limits;
        let layout = self.layout;
        let (instruction, success) = self.instruction()?;
        for topic in &self.joint_topics {
            if self
                .streams
                .get(*topic)
                .is_none_or(|s| s.samples.is_empty())
            {
                return Err(missing(path, topic, &self.present));
            }
        }
        for camera in &layout.cameras {
            if self
                .camera_streams
                .get(camera.topic.as_str())
                .is_none_or(|s| s.frames.is_empty())
            {
                return Err(missing(path, &camera.topic, &self.present));
            }
        }
        // Log times arrive in order within a topic (checked as read): no sort needed.
        let mut spans: Vec<(u64, u64)> = Vec::new();
        for topic in &self.joint_topics {
            let times: Vec<u64> = self.streams[*topic].samples.iter().map(|s| s.0).collect();
            check_gaps(path, topic, &times, limits)?;
            spans.push((times[0], times[times.len() - 1]));
        }
        for (topic, stream) in &self.camera_streams {
            let times: Vec<u64> = stream.frames.iter().map(|f| f.0).collect();
            check_gaps(path, topic, &times, limits)?;
            spans.push((times[0], times[times.len() - 1]));
        }
        let first = spans.iter().map(|s| s.0).min().unwrap_or(0);
        let last = spans.iter().map(|s| s.1).max().unwrap_or(0);
        if last - first > limits.max_duration_ns {
            return Err(limit(
                path,
                "max_duration_ns",
                format!(
                    "the recording lasts {} (log times {first} to {last} ns), more than {}",
                    secs(last - first),
                    secs(limits.max_duration_ns)
                ),
            ));
        }
        let streams = &self.streams;
        let stream = |t: &String| &streams[t.as_str()];
        let t0 = self
            .joint_topics
            .iter()
            .filter_map(|t| streams[*t].samples.first().map(|s| s.0))
            .max()
            .unwrap_or(0);
        let t1 = self
            .joint_topics
            .iter()
            .filter_map(|t| streams[*t].samples.last().map(|s| s.0))
            .min()
            .unwrap_or(0);
        let period = layout.period_ns();
        let n = grid_len(t0, t1, period);
        if n == 0 {
            return Err(Error::Recording {
                path: path.to_path_buf(),
                message: format!(
                    "the state and action topics do not overlap in time (latest start {t0} ns, earliest end {t1} ns)"
                ),
            });
        }
        if n > limits.max_frames {
            return Err(limit(
                path,
                "max_frames",
                format!(
                    "{n} frames at {} Hz, more than {}",
                    layout.rate_hz, limits.max_frames
                ),
            ));
        }
        let width = |topics: &[String]| -> u64 {
            topics
                .iter()
                .map(|t| stream(t).samples[0].1.len() as u64)
                .sum()
        };
        let values = n.saturating_mul(width(&layout.state_topics) + width(&layout.action_topics));
        if values > limits.max_grid_values {
            return Err(limit(
                path,
                "max_grid_values",
                format!(
                    "{n} frames of state and action hold {values} values, more than {}",
                    limits.max_grid_values
                ),
            ));
        }
        let frame_image_bytes: u64 = layout
            .cameras
            .iter()
            .map(|c| {
                let [h, w, ch] = self.camera_streams[c.topic.as_str()].frames[0].1.shape();
                (h * w * ch) as u64
            })
            .sum();
        let image_bytes = n.saturating_mul(frame_image_bytes);
        if image_bytes > limits.max_image_bytes {
            return Err(limit(
                path,
                "max_image_bytes",
                format!(
                    "{n} frames carry {image_bytes} bytes of images, more than {}",
                    limits.max_image_bytes
                ),
            ));
        }
        let times = grid(t0, t1, period, limits.max_frames).unwrap_or_default();
        let sample =
            |topics: &[String], t: u64, f: fn(&Series, u64) -> Vec<f64>| -> Result<Vec<f32>> {
                let mut out = Vec::new();
                for topic in topics {
                    for (i, v) in f(&stream(topic).samples, t).into_iter().enumerate() {
                        let x = v as f32;
                        if !x.is_finite() {
                            return Err(Error::Field {
                                path: path.to_path_buf(),
                                topic: topic.clone(),
                                field: format!("position[{i}]"),
                                message: format!("{v} does not fit in f32"),
                            });
                        }
                        out.push(x);
                    }
                }
                Ok(out)
            };
        let mut frames = Vec::with_capacity(times.len());
        for (k, &t) in times.iter().enumerate() {
            frames.push(Frame {
                frame_index: k,
                timestamp: ((t - t0) as f64 * 1e-9) as f32,
                state: sample(&layout.state_topics, t, linear)?,
                action: sample(&layout.action_topics, t, hold)?,
                // The image the robot had at t: the camera's latest frame at or before it.
                images: layout
                    .cameras
                    .iter()
                    .map(|c| {
                        let frames = &self.camera_streams[c.topic.as_str()].frames;
                        (c.name.clone(), frames[hold_index(frames, t)].1.clone())
                    })
                    .collect(),
            });
        }
        let names = |topics: &[String]| -> Vec<String> {
            topics
                .iter()
                .flat_map(|t| stream(t).names.clone().unwrap_or_default())
                .collect()
        };
        Ok(Recording {
            path: path.to_path_buf(),
            instruction,
            state_names: names(&layout.state_topics),
            action_names: names(&layout.action_topics),
            frames,
            metadata: std::mem::take(&mut self.metadata),
            success,
        })
    }
}

/// Refuses a log time earlier than the topic's previous one: a clock that went backwards
/// (NTP stepping it, a robot restarted mid-recording) interleaves two timelines.
fn check_order(path: &Path, topic: &str, previous: Option<u64>, log_time: u64) -> Result<()> {
    match previous {
        Some(p) if log_time < p => Err(limit(
            path,
            "monotonic_clock",
            format!(
                "topic `{topic}`: log time {log_time} ns comes after {p} ns: the clock went back {}",
                secs(p - log_time)
            ),
        )),
        _ => Ok(()),
    }
}

/// Refuses a gap in `times` (one topic's log times, in order) over `max_gap_ns` or
/// `max_gap_periods` median periods.
fn check_gaps(path: &Path, topic: &str, times: &[u64], limits: &RecordingLimits) -> Result<()> {
    let Some(gap) = long_gap(times, limits.max_gap_ns, limits.max_gap_periods) else {
        return Ok(());
    };
    let (name, bound) = match gap.limit {
        GapLimit::Absolute => ("max_gap_ns", secs(limits.max_gap_ns)),
        GapLimit::Periods => (
            "max_gap_periods",
            format!(
                "{} median periods of {}",
                limits.max_gap_periods,
                secs(gap.median_ns)
            ),
        ),
    };
    Err(limit(
        path,
        name,
        format!(
            "topic `{topic}`: {} between samples {} and {} (log times {} and {} ns), more than {bound}",
            secs(gap.to_ns.saturating_sub(gap.from_ns)),
            gap.index,
            gap.index + 1,
            gap.from_ns,
            gap.to_ns
        ),
    ))
}

/// At most `n` characters of `s`, with `...` when cut (for messages quoting untrusted text).
fn truncated(s: &str, n: usize) -> String {
    match s.char_indices().nth(n) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

/// Decodes one camera message, checks its size against the camera's first frame, resizes it
/// when the layout says so and appends it to `stream`. Returns the bytes of the image kept.
fn read_camera_frame(
    path: &Path,
    channel: &ChannelInfo,
    log_time: u64,
    data: &[u8],
    camera: &CameraTopic,
    stream: &mut CameraStream,
) -> Result<u64> {
    let field_err = |e: DecodeError| Error::Field {
        path: path.to_path_buf(),
        topic: camera.topic.clone(),
        field: e.field,
        message: format!("{} (message at log time {log_time} ns)", e.message),
    };
    let cdr = channel.message_encoding == "cdr";
    let image = match channel.schema.as_str() {
        IMAGE_SCHEMA if cdr => decode_raw(&stellar_ros2::Image::decode(data).map_err(field_err)?),
        COMPRESSED_IMAGE_SCHEMA if cdr => {
            decode_compressed(&CompressedImage::decode(data).map_err(field_err)?)
        }
        schema => {
            return Err(Error::Schema {
                path: path.to_path_buf(),
                topic: camera.topic.clone(),
                schema: schema.to_string(),
                encoding: channel.message_encoding.clone(),
                expected: CAMERA_SCHEMAS,
            });
        }
    }
    .map_err(field_err)?;
    match stream.sent_shape {
        None => stream.sent_shape = Some(image.shape()),
        Some(first) if first != image.shape() => {
            let [h, w, c] = image.shape();
            return Err(field_err(DecodeError::new(
                "data",
                format!(
                    "frame is {h}x{w}x{c} (height x width x channels), the topic's first frame was {}x{}x{}",
                    first[0], first[1], first[2]
                ),
            )));
        }
        Some(_) => {}
    }
    let image = match camera.resize {
        Some([h, w]) => resize_box(&image, h, w),
        None => image,
    };
    let [h, w, c] = image.shape();
    stream.frames.push((log_time, image));
    Ok((h * w * c) as u64)
}

fn missing(path: &Path, topic: &str, present: &BTreeSet<String>) -> Error {
    Error::MissingTopic {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        present: present.iter().cloned().collect(),
    }
}

fn check_schema(path: &Path, channel: &ChannelInfo, expected: &'static str) -> Result<()> {
    if channel.schema == expected && channel.message_encoding == "cdr" {
        return Ok(());
    }
    Err(Error::Schema {
        path: path.to_path_buf(),
        topic: channel.topic.clone(),
        schema: channel.schema.clone(),
        encoding: channel.message_encoding.clone(),
        expected,
    })
}
