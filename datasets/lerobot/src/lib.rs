//! LeRobot datasets for Stellar: a reader for v3.0 and v2.x (`meta/info.json`, task and
//! episode tables, parquet data with PNG images stored in parquet) and a v3.0 writer whose
//! output LeRobot's own loader reads. The writer also appends episodes and tasks to a dataset
//! it wrote, atomically ([`LeRobotWriter::append`], [`LeRobotWriter::commit`]).
//!
//! Videos are not decoded: declared video files are checked and reported (present or
//! missing) by [`LeRobotDataset::warnings`], and the tabular data is read regardless.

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
mod writer;

pub use error::{Error, Result};
pub use info::{Info, Version};
pub use meta::{EpisodeMeta, VideoRef};
pub use png_codec::{decode_png, encode_png};
pub use reader::{EpisodeStream, LeRobotDataset, VideoStatus};
pub use writer::{CameraSpec, LeRobotWriter, WriteSummary, WriterConfig, dir_size};
