//! Camera images of video features: an episode's frames from its window of a video file that
//! many episodes share (v3.0: `videos/<key>/from_timestamp` .. `to_timestamp` of the chunk
//! file; v2.x: a whole file per episode). A frame at `timestamp` gets the decoded frame whose
//! presentation time is nearest to `from_timestamp + timestamp`, within the tolerance, as
//! LeRobot's loader does.

use std::collections::BTreeMap;
use std::path::Path;

use stellar_data::{Frame, Image};
use stellar_video::VideoReader;

use crate::error::{Error, Result};

/// Open video files by feature key, kept while consecutive episodes read the same file.
#[derive(Default)]
pub(crate) struct VideoCache {
    open: BTreeMap<String, VideoReader>,
}

impl VideoCache {
    /// The images of video feature `key` for `frames`, decoded from `file` whose window for the
    /// episode is `window` (`None`: the whole file, from time 0). Each image must have the
    /// feature's `shape`. Errors name the feature and the file.
    pub(crate) fn frames(
        &mut self,
        key: &str,
        file: &Path,
        shape: &[usize],
        window: Option<(f64, f64)>,
        frames: &[Frame],
        tolerance_s: f64,
    ) -> Result<Vec<Image>> {
        let result = self.decode(key, file, shape, window, frames, tolerance_s);
        if result.is_err() {
            // A reader that failed part way may hold a half-flushed decoder: start afresh.
            self.open.remove(key);
        }
        result.map_err(|source| Error::Video {
            feature: key.to_string(),
            source,
        })
    }

    fn decode(
        &mut self,
        key: &str,
        file: &Path,
        shape: &[usize],
        window: Option<(f64, f64)>,
        frames: &[Frame],
        tolerance_s: f64,
    ) -> stellar_video::Result<Vec<Image>> {
        let reader = match self.open.remove(key) {
            Some(r) if r.path() == file => r,
            _ => VideoReader::open(file)?,
        };
        let reader = self.open.entry(key.to_string()).or_insert(reader);
        let (from, to) = window.unwrap_or((0.0, f64::INFINITY));
        let mut times = Vec::with_capacity(frames.len());
        for f in frames {
            let t = from + f64::from(f.timestamp);
            // Outside the episode's window the nearest frame belongs to another episode.
            if t < from - tolerance_s || t > to + tolerance_s {
                return Err(stellar_video::Error::Timestamp {
                    path: file.to_path_buf(),
                    timestamp: t,
                    message: format!(
                        "frame {} (timestamp {}) lies outside the episode's window {from:.6}..{to:.6} s",
                        f.frame_index, f.timestamp
                    ),
                });
            }
            times.push(t);
        }
        let images = reader.frames_at(&times, tolerance_s)?;
        if let Some(img) = images.first()
            && img.shape().as_slice() != shape
        {
            return Err(stellar_video::Error::Format {
                path: file.to_path_buf(),
                message: format!(
                    "decoded frames are {:?}, info.json declares {shape:?}",
                    img.shape()
                ),
            });
        }
        Ok(images)
    }
}
