//! Bounds on one recording: what a file may make the reader allocate, and the timing a
//! recording must have to become an episode.
//!
//! A recording comes from a robot, or from a stranger with a robot's token: nothing sized from
//! its contents is allocated before it is checked against these limits, and every refusal is an
//! [`Error::Limit`](crate::Error::Limit) naming the limit (the ingestion service answers it with
//! a 422). The defaults are generous for real demonstrations and small enough that a single
//! upload cannot take the service's memory.

/// Limits on one recording, checked before anything sized from the recording is allocated.
///
/// Field names are what errors name (`max_gap_ns`, ...). [`Default`] gives the defaults
/// documented on each field.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingLimits {
    /// Longest recording, from the first to the last sample of the layout's topics, in
    /// nanoseconds. Default 30 minutes: longer than any teleoperated or scripted demonstration
    /// episode we know of (LIBERO, robomimic, AgiBot World and Meta-World episodes last seconds
    /// to a few minutes), and it bounds the resampled grid together with `max_frames`.
    pub max_duration_ns: u64,
    /// Most frames of the resampled grid. Default 216,000: 30 minutes at 120 Hz, the highest
    /// control rate the fleet runs at.
    pub max_frames: u64,
    /// Longest gap between two consecutive samples of one topic, in nanoseconds. Default 1 s:
    /// interpolating state (or holding a command) over a longer gap invents a motion the robot
    /// never recorded; it is what a recording whose clock jumped looks like.
    pub max_gap_ns: u64,
    /// Longest gap between two consecutive samples of one topic, in multiples of the topic's
    /// median sampling period. Default 10: a topic that drops ten samples in a row has lost its
    /// signal (a sparse recording, a stalled driver), whatever its rate.
    pub max_gap_periods: u32,
    /// Most channels (topics) in one file. Default 1024: real robot recordings have tens to a
    /// few hundred topics; the bound stops a file of millions of empty channels.
    pub max_topics: usize,
    /// Largest record (one message, schema, channel or metadata record), in bytes, compressed
    /// or not. Default 64 MiB: a raw 4K RGB frame is 25 MB; a JointState message is well under
    /// a kilobyte.
    pub max_record_bytes: usize,
    /// Most bytes of records in one file, after decompressing its chunks. Default 2 GiB: about
    /// 30 minutes of two 50-joint JointState topics at 500 Hz; it stops a small compressed file
    /// from expanding into gigabytes (a zstd chunk of zeros compresses thousands to one).
    pub max_decompressed_bytes: u64,
    /// Most joints in one JointState message. Default 1024: a humanoid has about 50.
    pub max_joints: usize,
    /// Most state and action values of the resampled episode (frames x (state + action
    /// width)). Default 64 Mi (256 MiB of f32): 30 minutes at 120 Hz of a 150-value embodiment.
    pub max_grid_values: u64,
    /// Most bytes of decoded camera images, both the frames as read and the images the
    /// resampled frames carry. Default 4 GiB: a few minutes of 224 x 224 RGB at 30 fps fits many
    /// times over.
    pub max_image_bytes: u64,
    /// Longest instruction (task text), in characters. Default 512: instructions are one
    /// sentence ("Open the drawer."); the text becomes a task name in the dataset and in every
    /// report.
    pub max_instruction_chars: usize,
    /// Most bytes of MCAP metadata records (names, keys and values together). Default 64 KiB:
    /// the task record is a few hundred bytes; everything kept is stored in the episode's
    /// metadata.
    pub max_metadata_bytes: usize,
}

impl Default for RecordingLimits {
    fn default() -> Self {
        const MINUTE_NS: u64 = 60_000_000_000;
        Self {
            max_duration_ns: 30 * MINUTE_NS,
            max_frames: 216_000,
            max_gap_ns: 1_000_000_000,
            max_gap_periods: 10,
            max_topics: 1024,
            max_record_bytes: 64 << 20,
            max_decompressed_bytes: 2 << 30,
            max_joints: 1024,
            max_grid_values: 64 << 20,
            max_image_bytes: 4 << 30,
            max_instruction_chars: 512,
            max_metadata_bytes: 64 << 10,
        }
    }
}

/// Nanoseconds as seconds for messages (`0.015 s`; a jump from 1970 reads `1700000000 s`).
pub(crate) fn secs(ns: u64) -> String {
    // A division, not a product with 1e-9: it rounds 15 ms to exactly `0.015`.
    format!("{} s", ns as f64 / 1e9)
}
