//! FFmpeg's one-time process setup.

use std::sync::OnceLock;

/// Initialises FFmpeg once per process and quiets its log to errors: its info lines (one per
/// opened decoder) would drown a training run's output. Returns FFmpeg's error, if any.
pub(crate) fn init() -> std::result::Result<(), ffmpeg_next::Error> {
    static INIT: OnceLock<std::result::Result<(), ffmpeg_next::Error>> = OnceLock::new();
    *INIT.get_or_init(|| {
        ffmpeg_next::init()?;
        ffmpeg_next::log::set_level(ffmpeg_next::log::Level::Error);
        Ok(())
    })
}
