//! The MCAP topic flags of `stellar import` and `stellar serve`: which topics of a recording
//! make an episode, said once.

use stellar_mcap::{InstructionSource, RecordingLayout};

/// Which topics of an MCAP recording make an episode's state, action and instruction.
#[derive(Debug, Clone, clap::Args)]
pub struct McapTopicArgs {
    /// MCAP: JointState topics of the state, in order, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "/joint_states")]
    pub state_topic: Vec<String>,
    /// MCAP: JointState command topics of the action, in order, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "/joint_command")]
    pub action_topic: Vec<String>,
    /// MCAP: a `std_msgs/msg/String` topic holding the instruction; default the
    /// `instruction` key of the recording's `task` metadata record.
    #[arg(long)]
    pub instruction_topic: Option<String>,
}

impl McapTopicArgs {
    /// The recordings' layout these flags ask for, resampled to `rate_hz`, without cameras.
    pub fn layout(&self, rate_hz: f64) -> RecordingLayout {
        RecordingLayout::new(
            self.state_topic.clone(),
            self.action_topic.clone(),
            match &self.instruction_topic {
                Some(t) => InstructionSource::Topic(t.clone()),
                None => InstructionSource::Metadata {
                    name: "task".into(),
                    key: "instruction".into(),
                },
            },
            rate_hz,
        )
    }
}
