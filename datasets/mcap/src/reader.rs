//! Reading one MCAP recording of a robot episode: JointState state and command topics,
//! the instruction, resampled to the layout's rate.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use stellar_data::{Episode, Frame, Image, Task};
use stellar_ros2::{
    COMPRESSED_IMAGE_SCHEMA, CompressedImage, DecodeError, IMAGE_SCHEMA, Message,
    decode_joint_state, decode_string,
};

use crate::camera::{decode_compressed, decode_raw, resize_box};
use crate::error::{Error, Result};
use crate::layout::{CameraTopic, InstructionSource, RecordingLayout};
use crate::resample::{Series, grid, hold, hold_index, linear};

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

/// Reads `path` under `layout`. Errors name the file, and for bad data the topic and field.
pub fn read_recording(path: &Path, layout: &RecordingLayout) -> Result<Recording> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_recording_bytes(path, &bytes, layout)
}

/// Reads a recording already in memory (an upload before it is stored, say); `path` is the
/// name errors and the episode's `source` give it.
pub fn read_recording_bytes(
    path: &Path,
    bytes: &[u8],
    layout: &RecordingLayout,
) -> Result<Recording> {
    layout.validate()?;
    let mcap_err = |source| Error::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let joint_topics: BTreeSet<&str> = layout
        .state_topics
        .iter()
        .chain(&layout.action_topics)
        .map(String::as_str)
        .collect();
    let instruction_topic = match &layout.instruction {
        InstructionSource::Topic(t) => Some(t.as_str()),
        InstructionSource::Metadata { .. } => None,
    };
    let cameras: BTreeMap<&str, &CameraTopic> = layout
        .cameras
        .iter()
        .map(|c| (c.topic.as_str(), c))
        .collect();
    let mut camera_streams: BTreeMap<&str, CameraStream> = BTreeMap::new();
    let mut streams: BTreeMap<String, Stream> = BTreeMap::new();
    let mut present = BTreeSet::new();
    let mut topic_instruction: Option<(u64, String)> = None;
    for message in mcap::MessageStream::new(bytes).map_err(mcap_err)? {
        let message = message.map_err(mcap_err)?;
        let topic = message.channel.topic.as_str();
        present.insert(topic.to_string());
        let field_err = |e: DecodeError| Error::Field {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            field: e.field,
            message: format!(
                "{} (message at log time {} ns)",
                e.message, message.log_time
            ),
        };
        if let Some(camera) = cameras.get(topic) {
            let stream = camera_streams.entry(camera.topic.as_str()).or_default();
            read_camera_frame(path, &message, camera, stream)?;
        } else if Some(topic) == instruction_topic {
            check_schema(path, &message.channel, STRING_SCHEMA)?;
            let text = decode_string(&message.data).map_err(field_err)?;
            if topic_instruction
                .as_ref()
                .is_none_or(|(t, _)| message.log_time < *t)
            {
                topic_instruction = Some((message.log_time, text));
            }
        } else if joint_topics.contains(topic) {
            check_schema(path, &message.channel, JOINT_STATE_SCHEMA)?;
            let msg = decode_joint_state(&message.data).map_err(field_err)?;
            let stream = streams.entry(topic.to_string()).or_default();
            let bad = |field: String, what: String| Error::Field {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                field,
                message: format!("{what} (message at log time {} ns)", message.log_time),
            };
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
            stream.samples.push((message.log_time, msg.position));
        }
    }
    let metadata = read_metadata(path, bytes)?;
    let (instruction, success) = match &layout.instruction {
        InstructionSource::Topic(t) => match topic_instruction {
            Some((_, text)) => (text, None),
            None => return Err(missing(path, t, &present)),
        },
        InstructionSource::Metadata { name, key } => {
            let field = |message: String| Error::Field {
                path: path.to_path_buf(),
                topic: format!("metadata:{name}"),
                field: key.clone(),
                message,
            };
            let record = metadata.get(name).ok_or_else(|| {
                field(format!(
                    "no metadata record `{name}` (records present: {:?})",
                    metadata.keys().collect::<Vec<_>>()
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
                        message: format!("expected `true` or `false`, got `{other}`"),
                    });
                }
            };
            (text.clone(), success)
        }
    };
    if instruction.trim().is_empty() {
        return Err(Error::Recording {
            path: path.to_path_buf(),
            message: "the instruction is empty".into(),
        });
    }
    for topic in &joint_topics {
        if streams.get(*topic).is_none_or(|s| s.samples.is_empty()) {
            return Err(missing(path, topic, &present));
        }
    }
    for camera in &layout.cameras {
        if camera_streams
            .get(camera.topic.as_str())
            .is_none_or(|s| s.frames.is_empty())
        {
            return Err(missing(path, &camera.topic, &present));
        }
    }
    // Chunks need not be in log-time order across the file.
    for s in streams.values_mut() {
        s.samples.sort_by_key(|(t, _)| *t);
    }
    for s in camera_streams.values_mut() {
        s.frames.sort_by_key(|(t, _)| *t);
    }
    let stream = |t: &String| &streams[t.as_str()];
    let t0 = joint_topics
        .iter()
        .filter_map(|t| streams[*t].samples.first().map(|s| s.0))
        .max()
        .unwrap_or(0);
    let t1 = joint_topics
        .iter()
        .filter_map(|t| streams[*t].samples.last().map(|s| s.0))
        .min()
        .unwrap_or(0);
    let times = grid(t0, t1, layout.period_ns());
    if times.is_empty() {
        return Err(Error::Recording {
            path: path.to_path_buf(),
            message: format!(
                "the state and action topics do not overlap in time (latest start {t0} ns, earliest end {t1} ns)"
            ),
        });
    }
    let sample = |topics: &[String], t: u64, f: fn(&Series, u64) -> Vec<f64>| -> Result<Vec<f32>> {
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
                    let frames = &camera_streams[c.topic.as_str()].frames;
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
        metadata,
        success,
    })
}

/// Decodes one camera message, checks its size against the camera's first frame, resizes it
/// when the layout says so and appends it to `stream`.
fn read_camera_frame(
    path: &Path,
    message: &mcap::Message<'_>,
    camera: &CameraTopic,
    stream: &mut CameraStream,
) -> Result<()> {
    let schema = message
        .channel
        .schema
        .as_ref()
        .map(|s| s.name.as_str())
        .unwrap_or("");
    let field_err = |e: DecodeError| Error::Field {
        path: path.to_path_buf(),
        topic: camera.topic.clone(),
        field: e.field,
        message: format!(
            "{} (message at log time {} ns)",
            e.message, message.log_time
        ),
    };
    let image = match schema {
        IMAGE_SCHEMA if message.channel.message_encoding == "cdr" => {
            decode_raw(&stellar_ros2::Image::decode(&message.data).map_err(field_err)?)
        }
        COMPRESSED_IMAGE_SCHEMA if message.channel.message_encoding == "cdr" => {
            decode_compressed(&CompressedImage::decode(&message.data).map_err(field_err)?)
        }
        _ => {
            return Err(Error::Schema {
                path: path.to_path_buf(),
                topic: camera.topic.clone(),
                schema: schema.to_string(),
                encoding: message.channel.message_encoding.clone(),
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
    stream.frames.push((message.log_time, image));
    Ok(())
}

fn missing(path: &Path, topic: &str, present: &BTreeSet<String>) -> Error {
    Error::MissingTopic {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        present: present.iter().cloned().collect(),
    }
}

fn check_schema(path: &Path, channel: &mcap::Channel<'_>, expected: &'static str) -> Result<()> {
    let schema = channel
        .schema
        .as_ref()
        .map(|s| s.name.as_str())
        .unwrap_or("");
    if schema == expected && channel.message_encoding == "cdr" {
        return Ok(());
    }
    Err(Error::Schema {
        path: path.to_path_buf(),
        topic: channel.topic.clone(),
        schema: schema.to_string(),
        encoding: channel.message_encoding.clone(),
        expected,
    })
}

/// Every metadata record of the file (they live outside chunks, so a linear scan finds them).
fn read_metadata(path: &Path, bytes: &[u8]) -> Result<BTreeMap<String, BTreeMap<String, String>>> {
    let mut out = BTreeMap::new();
    let reader = mcap::read::LinearReader::new(bytes).map_err(|source| Error::Mcap {
        path: path.to_path_buf(),
        source,
    })?;
    for record in reader {
        let record = record.map_err(|source| Error::Mcap {
            path: path.to_path_buf(),
            source,
        })?;
        if let Record::Metadata(m) = record {
            out.insert(m.name, m.metadata);
        }
    }
    Ok(out)
}
