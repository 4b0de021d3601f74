//! What the robot sink's tests share, and `pipeline/tests/deploy.rs` with them (it includes
//! this file): a G1's MCAP log read back as a fleet recording, a deploy log's events, the
//! task's metadata record.
// Each test binary uses its own part of this module.
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::Path;

use stellar_mcap::{InstructionSource, RecordingLayout};
use stellar_robot::{EVENT_TOPIC, Embodiment, wire};

/// A log of `g1` as a fleet recording: the state on `state_topics`, the actions on the G1's
/// command topics, the instruction in the `task` metadata record ([`task_metadata`]).
pub fn recording_layout(g1: &Embodiment, state_topics: Vec<String>) -> RecordingLayout {
    RecordingLayout {
        state_topics,
        action_topics: g1.command_topics(),
        instruction: InstructionSource::Metadata {
            name: "task".into(),
            key: "instruction".into(),
        },
        rate_hz: g1.control_rate_hz,
        cameras: Vec::new(),
    }
}

/// A deploy log of `g1` as a fleet recording: the states the robot reported
/// ([`wire::STATE_TOPIC`]) and the commands it was sent.
pub fn deploy_log_layout(g1: &Embodiment) -> RecordingLayout {
    recording_layout(g1, vec![wire::STATE_TOPIC.to_string()])
}

/// The `task` metadata record that names a recording's instruction.
pub fn task_metadata(instruction: &str) -> BTreeMap<String, String> {
    BTreeMap::from([("instruction".to_string(), instruction.to_string())])
}

/// The deploy log's events, decoded from their `std_msgs/String` JSON.
pub fn deploy_events(path: &Path) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == EVENT_TOPIC)
        .map(|m| serde_json::from_str(&stellar_ros2::decode_string(&m.data).unwrap()).unwrap())
        .collect()
}
