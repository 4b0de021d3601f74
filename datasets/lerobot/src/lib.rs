//! LeRobot datasets for Stellar: a reader for v3.0 and v2.x (`meta/info.json`, task and
//! episode tables, parquet data with PNG images stored in parquet, camera videos decoded
//! through `stellar-video`) and a v3.0 writer whose output LeRobot's own loader reads, with
//! cameras as PNG images or as AV1 video. The writer also appends episodes and tasks to a
//! dataset it wrote, atomically ([`LeRobotWriter::append`], [`LeRobotWriter::commit`]).
//!
//! Video features are decoded into the frames' images by default; a missing, corrupt or
//! truncated video, or a frame timestamp it lacks, fails the episode's read naming the file
//! and the feature. [`VideoMode::Skip`] reads the tabular data of datasets shipped without
//! their videos; [`LeRobotDataset::warnings`] lists missing files either way.

mod append;
mod columns;
mod commit;
mod error;
mod info;
pub mod keys;
mod meta;
mod meta_write;
mod parquet_io;
mod png_codec;
mod reader;
mod stats;
mod video_frames;
mod writer;

pub use error::{Error, Result};
pub use info::{Info, Version};
pub use meta::{EpisodeMeta, VideoRef};
pub use png_codec::{decode_png, encode_png};
pub use reader::{EpisodeStream, LeRobotDataset, ReadOptions, VideoMode, VideoStatus};
pub use stellar_video::{Codec as VideoCodec, EncoderSettings};
pub use writer::{CameraSpec, LeRobotWriter, WriteSummary, WriterConfig, dir_size};
