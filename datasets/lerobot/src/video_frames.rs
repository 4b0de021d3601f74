//! Camera images of video features: an episode's frames from its window of a video file that
//! many episodes share (v3.0: `videos/<key>/from_timestamp` .. `to_timestamp` of the chunk
//! file; v2.x: a whole file per episode). A frame at `timestamp` gets the decoded frame whose
//! presentation time is nearest to `from_timestamp + timestamp`, within the tolerance, as
//! LeRobot's loader does. The features of an episode are decoded side by side, one thread
//! each, and their files stay open for the next episode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use stellar_data::{Frame, Image};
use stellar_video::VideoReader;

use crate::columns::cores;
use crate::error::{Error, Result};

/// Open video files by feature key, kept while consecutive episodes read the same file.
#[derive(Default)]
pub(crate) struct VideoCache {
    open: BTreeMap<String, VideoReader>,
}

impl std::fmt::Debug for VideoCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.open.values().map(VideoReader::path))
            .finish()
    }
}

/// One video feature of an episode to decode.
pub(crate) struct VideoRequest<'a> {
    /// The feature's key.
    pub key: &'a str,
    /// The file holding the episode's frames.
    pub file: PathBuf,
    /// The feature's `[height, width, 3]`.
    pub shape: &'a [usize],
    /// The episode's window of the file (`None`: the whole file, from time 0).
    pub window: Option<(f64, f64)>,
}

impl VideoCache {
    /// The images of every feature of `requests` for `frames` (one list per request, in
    /// order), decoded side by side. Each image must have its feature's shape. Errors name the
    /// feature and the file (the first failing request's, in order).
    pub(crate) fn frames(
        &mut self,
        requests: &[VideoRequest<'_>],
        frames: &[Frame],
        tolerance_s: f64,
    ) -> Result<Vec<Vec<Image>>> {
        let jobs: Vec<(&VideoRequest<'_>, Option<VideoReader>)> = requests
            .iter()
            .map(|r| (r, self.open.remove(r.key)))
            .collect();
        let run = |(r, reader): (&VideoRequest<'_>, Option<VideoReader>)| {
            decode(reader, r, frames, tolerance_s)
        };
        let done: Vec<(Option<VideoReader>, stellar_video::Result<Vec<Image>>)> =
            if jobs.len() > 1 && cores() > 1 {
                std::thread::scope(|s| {
                    let handles: Vec<_> = jobs
                        .into_iter()
                        .map(|job| s.spawn(move || run(job)))
                        .collect();
                    handles
                        .into_iter()
                        .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                        .collect()
                })
            } else {
                jobs.into_iter().map(run).collect()
            };
        let mut out = Vec::with_capacity(requests.len());
        let mut first_error = None;
        for (r, (reader, result)) in requests.iter().zip(done) {
            match result {
                Ok(images) => {
                    if let Some(reader) = reader {
                        self.open.insert(r.key.to_string(), reader);
                    }
                    out.push(images);
                }
                // A reader that failed part way may hold a half-flushed decoder: it is dropped,
                // and the next episode opens the file afresh.
                Err(source) => {
                    first_error.get_or_insert(Error::Video {
                        feature: r.key.to_string(),
                        source,
                    });
                }
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }
}

/// The images of request `r` for `frames`, from `reader` when it has `r`'s file open, else
/// from the file opened afresh; the reader comes back for the next episode.
fn decode(
    reader: Option<VideoReader>,
    r: &VideoRequest<'_>,
    frames: &[Frame],
    tolerance_s: f64,
) -> (Option<VideoReader>, stellar_video::Result<Vec<Image>>) {
    let mut reader = match reader {
        Some(reader) if reader.path() == r.file => reader,
        _ => match VideoReader::open(&r.file) {
            Ok(reader) => reader,
            Err(e) => return (None, Err(e)),
        },
    };
    let result = images_of(&mut reader, &r.file, r.shape, r.window, frames, tolerance_s);
    (Some(reader), result)
}

fn images_of(
    reader: &mut VideoReader,
    file: &Path,
    shape: &[usize],
    window: Option<(f64, f64)>,
    frames: &[Frame],
    tolerance_s: f64,
) -> stellar_video::Result<Vec<Image>> {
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
