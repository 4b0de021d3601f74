//! The deploy log: joint commands (and the robot's state) as ROS 2
//! `sensor_msgs/msg/JointState` messages (CDR) in an MCAP file, one channel per topic,
//! replayable by the robot's ROS 2 bridge; what the safety layer did as `std_msgs/msg/String`
//! events on [`EVENT_TOPIC`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use stellar_ros2::{
    JOINT_STATE_DEFINITION, JOINT_STATE_SCHEMA, MESSAGE_ENCODING, Message, SCHEMA_ENCODING,
    STRING_DEFINITION, STRING_SCHEMA, StringMsg, encode_joint_state,
};

use crate::error::{Error, Result};
use crate::transport::{CommandTransport, JointCommand};

/// MCAP profile of ROS 2 recordings.
const PROFILE: &str = "ros2";
/// Topic of the deployment's events (one JSON object per `std_msgs/msg/String`).
pub const EVENT_TOPIC: &str = "/stellar/deploy/events";

/// An MCAP file of joint commands.
pub struct McapLog {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    schema_id: u16,
    channels: BTreeMap<String, u16>,
    event_channel: Option<u16>,
    sequence: u32,
    frame_id: String,
}

impl std::fmt::Debug for McapLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLog")
            .field("path", &self.path)
            .field("channels", &self.channels)
            .field("finished", &self.writer.is_none())
            .finish_non_exhaustive()
    }
}

impl McapLog {
    /// Creates (truncates) `path` and registers the JointState schema.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|source| Error::Io {
            action: "create MCAP log",
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_err = |source| Error::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let schema_id = writer
            .add_schema(
                JOINT_STATE_SCHEMA,
                SCHEMA_ENCODING,
                JOINT_STATE_DEFINITION.as_bytes(),
            )
            .map_err(mcap_err)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            schema_id,
            channels: BTreeMap::new(),
            event_channel: None,
            sequence: 0,
            frame_id: String::new(),
        })
    }

    /// Sets the `header.frame_id` of later messages (empty by default).
    pub fn with_frame_id(mut self, frame_id: impl Into<String>) -> Self {
        self.frame_id = frame_id.into();
        self
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes an MCAP metadata record (e.g. `task` with `instruction`, so the recording reads
    /// back as an episode of that task).
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        let path = self.path.clone();
        self.writer_mut()?
            .write_metadata(&Metadata {
                name: name.to_string(),
                metadata: entries,
            })
            .map_err(|source| Error::Mcap { path, source })
    }

    /// Writes one event (a line of text, e.g. JSON) on [`EVENT_TOPIC`] at `stamp_ns`.
    pub fn write_event(&mut self, stamp_ns: u64, text: &str) -> Result<()> {
        let path = self.path.clone();
        let mcap_err = |source| Error::Mcap {
            path: path.clone(),
            source,
        };
        let channel_id = match self.event_channel {
            Some(id) => id,
            None => {
                let writer = self.writer_mut()?;
                let schema = writer
                    .add_schema(STRING_SCHEMA, SCHEMA_ENCODING, STRING_DEFINITION.as_bytes())
                    .map_err(mcap_err)?;
                let id = writer
                    .add_channel(schema, EVENT_TOPIC, MESSAGE_ENCODING, &BTreeMap::new())
                    .map_err(mcap_err)?;
                self.event_channel = Some(id);
                id
            }
        };
        let data = StringMsg {
            data: text.to_string(),
        }
        .encode();
        self.write_message(channel_id, stamp_ns, &data)
    }

    /// One message on a known channel, stamped `stamp_ns` (log and publish time), with the
    /// log's next sequence number.
    fn write_message(&mut self, channel_id: u16, stamp_ns: u64, data: &[u8]) -> Result<()> {
        let path = self.path.clone();
        let sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer_mut()?
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence,
                    log_time: stamp_ns,
                    publish_time: stamp_ns,
                },
                data,
            )
            .map_err(|source| Error::Mcap { path, source })
    }

    fn writer_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        let path = self.path.display().to_string();
        self.writer
            .as_mut()
            .ok_or_else(|| Error::Transport(format!("{path}: MCAP log already finished")))
    }
}

impl CommandTransport for McapLog {
    fn send(&mut self, command: &JointCommand) -> Result<()> {
        let path = self.path.clone();
        let mcap_err = |source| Error::Mcap {
            path: path.clone(),
            source,
        };
        let schema_id = self.schema_id;
        let data = encode_joint_state(
            command.stamp_ns,
            &self.frame_id,
            &command.names,
            &command.positions,
        );
        let known = self.channels.get(&command.topic).copied();
        let writer = self.writer_mut()?;
        let channel_id = match known {
            Some(id) => id,
            None => {
                let id = writer
                    .add_channel(
                        schema_id,
                        &command.topic,
                        MESSAGE_ENCODING,
                        &BTreeMap::new(),
                    )
                    .map_err(mcap_err)?;
                self.channels.insert(command.topic.clone(), id);
                id
            }
        };
        self.write_message(channel_id, command.stamp_ns, &data)
    }

    fn finish(&mut self) -> Result<()> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        let path = self.path.clone();
        writer.finish().map_err(|source| Error::Mcap {
            path: path.clone(),
            source,
        })?;
        // finish() flushed the MCAP records into the BufWriter; push them to the file.
        let mut inner = writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|source| Error::Io {
            action: "flush MCAP log",
            path,
            source,
        })
    }
}
