//! MP4 camera streams for Stellar, through FFmpeg's libraries (`ffmpeg-next` on the system's
//! libavcodec / libavformat / libswscale, which `scripts/video-env.sh` installs).
//!
//! - [`VideoReader`] decodes a file's video stream (AV1 through libdav1d, H.264, HEVC, anything
//!   the linked libavcodec decodes) to RGB [`Image`](stellar_data::Image)s, a time window at a
//!   time, and maps query timestamps to the decoded frames whose presentation time is nearest,
//!   within a tolerance, as LeRobot's `decode_video_frames` does.
//! - [`VideoEncoder`] writes RGB images as an MP4 video, by default with LeRobot's settings
//!   (`libsvtav1`, `yuv420p`, GOP 2, CRF 30, preset 12: [`EncoderSettings::lerobot`]).
//! - [`psnr`] compares a decoded frame with its source; [`pattern`] makes frames to test with.
//!
//! Knows nothing of LeRobot's dataset layout: `stellar-lerobot` picks the file and the window.

mod decode;
mod encode;
mod error;
mod ffmpeg_init;
pub mod pattern;
mod quality;

pub use decode::{DecodedFrame, VideoInfo, VideoReader, probe};
pub use encode::{Codec, EncoderSettings, VideoEncoder};
pub use error::{Error, Result};
pub use quality::psnr;

/// Re-exported dependency crates.
pub mod external {
    pub use ffmpeg_next;
}
