//! Decoding: one MP4 (or any container libavformat reads) file's best video stream to RGB
//! images, by time window, with LeRobot's nearest-frame rule for query timestamps.

use std::path::{Path, PathBuf};

use ff::codec::Id;
use ff::format::Pixel;
use ff::software::scaling;
use ffmpeg_next as ff;
use stellar_data::Image;

use crate::error::{Error, Result};
use crate::ffmpeg_init::init;

/// What a file's video stream declares.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoInfo {
    /// Frame width in pixels.
    pub width: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// Codec name as FFmpeg spells it (`av1`, `h264`, `hevc`): LeRobot's `video.codec`.
    pub codec: String,
    /// Pixel format (`yuv420p`, ...): LeRobot's `video.pix_fmt`.
    pub pix_fmt: String,
    /// Average frame rate (frames per second), 0 when the container does not say.
    pub fps: f64,
    /// Frame count the container declares (0 when unknown).
    pub frames: usize,
    /// Name of the decoder used (`libdav1d` for AV1).
    pub decoder: String,
}

/// One decoded frame: its presentation time and its RGB pixels.
#[derive(Clone, Debug)]
pub struct DecodedFrame {
    /// Presentation time, seconds in the file's timeline.
    pub pts: f64,
    /// RGB, `height x width x 3`.
    pub image: Image,
}

/// An open video file. Decodes windows of its timeline ([`decode_range`](Self::decode_range))
/// and frames at query timestamps ([`frames_at`](Self::frames_at)); each call seeks, so calls
/// may come in any order.
pub struct VideoReader {
    path: PathBuf,
    input: ff::format::context::Input,
    stream: usize,
    time_base: f64,
    decoder: ff::decoder::Video,
    info: VideoInfo,
}

/// RGB conversion of the last source format and size seen. Lives for one decode call: FFmpeg's
/// scaling context is not `Send`, and a reader must be (datasets stream on worker threads).
type Converter = Option<(Pixel, u32, u32, scaling::Context)>;

/// The decoder to use for `id`: libdav1d for AV1 where the build has it (FFmpeg's native AV1
/// decoder needs a hardware accelerator in the 5.x series), else FFmpeg's default.
fn pick_decoder(id: Id) -> Option<ff::Codec> {
    if id == Id::AV1
        && let Some(c) = ff::decoder::find_by_name("libdav1d")
    {
        return Some(c);
    }
    ff::decoder::find(id)
}

/// Opens `path` and reads what its video stream declares.
pub fn probe(path: impl AsRef<Path>) -> Result<VideoInfo> {
    VideoReader::open(path).map(|r| r.info)
}

/// The error-as-end-of-output test of `receive_frame` / `receive_packet`.
pub(crate) fn is_drained(e: &ff::Error) -> bool {
    matches!(e, ff::Error::Eof)
        || matches!(e, ff::Error::Other { errno } if *errno == ff::error::EAGAIN)
}

impl VideoReader {
    /// Opens `path` and the decoder of its best video stream.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        init().map_err(Error::ffmpeg("initialising FFmpeg", &path))?;
        if !path.is_file() {
            return Err(Error::format(&path, "video file is missing"));
        }
        let input = ff::format::input(&path).map_err(Error::ffmpeg("opening video", &path))?;
        let stream = input
            .streams()
            .best(ff::media::Type::Video)
            .ok_or_else(|| Error::format(&path, "the file has no video stream"))?;
        let index = stream.index();
        let tb = stream.time_base();
        let time_base = f64::from(tb.numerator()) / f64::from(tb.denominator().max(1));
        let rate = stream.avg_frame_rate();
        let fps = if rate.denominator() > 0 {
            f64::from(rate.numerator()) / f64::from(rate.denominator())
        } else {
            0.0
        };
        let frames = usize::try_from(stream.frames()).unwrap_or(0);
        let params = stream.parameters();
        let id = params.id();
        let codec = pick_decoder(id).ok_or_else(|| {
            Error::format(&path, format!("no decoder for codec {id:?} in this FFmpeg"))
        })?;
        let mut ctx = ff::codec::context::Context::from_parameters(params)
            .map_err(Error::ffmpeg("reading codec parameters", &path))?;
        // One thread per core, as PyAV (LeRobot's backend) opens decoders; FFmpeg's own
        // default is a single thread.
        ctx.set_threading(ff::codec::threading::Config {
            kind: ff::codec::threading::Type::Frame,
            count: 0,
            ..Default::default()
        });
        let decoder = ctx
            .decoder()
            .open_as(codec)
            .and_then(|o| o.video())
            .map_err(Error::ffmpeg("opening decoder", &path))?;
        let pix_fmt = decoder.format();
        let info = VideoInfo {
            width: decoder.width() as usize,
            height: decoder.height() as usize,
            codec: codec_name(id),
            pix_fmt: pixel_name(pix_fmt),
            fps,
            frames,
            decoder: codec.name().to_string(),
        };
        Ok(Self {
            path,
            input,
            stream: index,
            time_base,
            decoder,
            info,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the video stream declares.
    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// Every frame whose presentation time lies in `[from_s, to_s]`, in presentation order.
    /// Seeks to the last keyframe at or before `from_s` and decodes from there; stops at the
    /// first frame past `to_s` or at the end of the file. A read or decode error (corrupt or
    /// truncated data) is an error naming the file.
    pub fn decode_range(&mut self, from_s: f64, to_s: f64) -> Result<Vec<DecodedFrame>> {
        // AV_TIME_BASE (microseconds), rounded down so the keyframe at `from_s` itself is found.
        let target = (from_s.max(0.0) * 1e6).floor() as i64;
        self.input
            // ffmpeg-next passes the range's end as avformat_seek_file's (inclusive) max_ts.
            .seek(target, ..target)
            .map_err(Error::ffmpeg("seeking video", &self.path))?;
        self.decoder.flush();
        let mut out = Vec::new();
        let mut conv: Converter = None;
        let mut packet = ff::Packet::empty();
        loop {
            match packet.read(&mut self.input) {
                Ok(()) => {
                    if packet.stream() != self.stream {
                        continue;
                    }
                    self.decoder
                        .send_packet(&packet)
                        .map_err(Error::ffmpeg("decoding video", &self.path))?;
                    if self.drain(&mut out, &mut conv, from_s, to_s)? {
                        break;
                    }
                }
                Err(ff::Error::Eof) => {
                    self.decoder
                        .send_eof()
                        .map_err(Error::ffmpeg("decoding video", &self.path))?;
                    self.drain(&mut out, &mut conv, from_s, to_s)?;
                    break;
                }
                Err(e) => {
                    return Err(Error::Ffmpeg {
                        action: "reading video",
                        path: self.path.clone(),
                        source: e,
                    });
                }
            }
        }
        Ok(out)
    }

    /// Every frame of the file, in presentation order.
    pub fn decode_all(&mut self) -> Result<Vec<DecodedFrame>> {
        self.decode_range(0.0, f64::INFINITY)
    }

    /// The frame nearest to each of `timestamps` (seconds in the file's timeline), which must
    /// each have a decoded frame within `tolerance_s`, else an error naming the timestamp, the
    /// nearest frame and the file (LeRobot's `decode_video_frames` rule).
    pub fn frames_at(&mut self, timestamps: &[f64], tolerance_s: f64) -> Result<Vec<Image>> {
        let Some(lo) = timestamps.iter().copied().reduce(f64::min) else {
            return Ok(Vec::new());
        };
        let hi = timestamps.iter().copied().fold(lo, f64::max);
        if !lo.is_finite() || !hi.is_finite() {
            return Err(Error::Timestamp {
                path: self.path.clone(),
                timestamp: if lo.is_finite() { hi } else { lo },
                message: "not a finite time".into(),
            });
        }
        let frames = self.decode_range(lo - tolerance_s, hi + tolerance_s)?;
        let mut picks = Vec::with_capacity(timestamps.len());
        for &t in timestamps {
            // Frames come in presentation order: the nearest is beside the insertion point.
            let at = frames.partition_point(|f| f.pts < t);
            let nearest = [at.checked_sub(1), Some(at)]
                .into_iter()
                .flatten()
                .filter(|&i| i < frames.len())
                .min_by(|&a, &b| {
                    (frames[a].pts - t)
                        .abs()
                        .total_cmp(&(frames[b].pts - t).abs())
                });
            match nearest {
                Some(i) if (frames[i].pts - t).abs() <= tolerance_s => picks.push(i),
                Some(i) => {
                    return Err(Error::Timestamp {
                        path: self.path.clone(),
                        timestamp: t,
                        message: format!(
                            "the nearest decoded frame is at {:.6} s, beyond the tolerance of {tolerance_s} s",
                            frames[i].pts
                        ),
                    });
                }
                None => {
                    return Err(Error::Timestamp {
                        path: self.path.clone(),
                        timestamp: t,
                        message: format!(
                            "no frame decoded within {tolerance_s} s (the file has {} declared frames at {:.3} fps; truncated, or the timestamp is past its end)",
                            self.info.frames, self.info.fps
                        ),
                    });
                }
            }
        }
        // Each decoded frame is moved to the last timestamp that picks it, copied for the
        // others (a frame picked twice: timestamps closer together than the frame rate).
        let mut uses = vec![0usize; frames.len()];
        for &i in &picks {
            uses[i] += 1;
        }
        let mut images: Vec<Option<Image>> = frames.into_iter().map(|f| Some(f.image)).collect();
        let mut out = Vec::with_capacity(picks.len());
        for i in picks {
            uses[i] -= 1;
            let image = if uses[i] == 0 {
                images[i].take()
            } else {
                images[i].clone()
            };
            out.push(image.ok_or_else(|| Error::format(&self.path, "a decoded frame used up"))?);
        }
        Ok(out)
    }

    /// Receives every frame the decoder has ready, keeping those in `[from_s, to_s]`. Returns
    /// whether a frame past `to_s` came out (nothing later is wanted).
    fn drain(
        &mut self,
        out: &mut Vec<DecodedFrame>,
        conv: &mut Converter,
        from_s: f64,
        to_s: f64,
    ) -> Result<bool> {
        let mut frame = ff::frame::Video::empty();
        let mut past = false;
        loop {
            match self.decoder.receive_frame(&mut frame) {
                Ok(()) => {}
                Err(e) if is_drained(&e) => return Ok(past),
                Err(e) => {
                    return Err(Error::Ffmpeg {
                        action: "decoding video",
                        path: self.path.clone(),
                        source: e,
                    });
                }
            }
            let Some(ts) = frame.timestamp().or_else(|| frame.pts()) else {
                return Err(Error::format(
                    &self.path,
                    "a decoded frame carries no presentation time",
                ));
            };
            let pts = ts as f64 * self.time_base;
            if pts > to_s {
                past = true;
                continue;
            }
            if pts >= from_s {
                let image = to_rgb(&self.path, conv, &frame)?;
                out.push(DecodedFrame { pts, image });
            }
        }
    }
}

/// Converts a decoded frame to packed RGB (FFmpeg's default BT.601 limited-range matrix, the
/// one encoders fed RGB through swscale, PyAV and LeRobot included, use).
fn to_rgb(path: &Path, conv: &mut Converter, frame: &ff::frame::Video) -> Result<Image> {
    let (fmt, w, h) = (frame.format(), frame.width(), frame.height());
    let fresh = !matches!(conv, Some((f, sw, sh, _)) if (*f, *sw, *sh) == (fmt, w, h));
    if fresh {
        let ctx = scaling::Context::get(fmt, w, h, Pixel::RGB24, w, h, scaling::Flags::BILINEAR)
            .map_err(Error::ffmpeg("creating RGB converter", path))?;
        *conv = Some((fmt, w, h, ctx));
    }
    let Some((_, _, _, scaler)) = conv.as_mut() else {
        return Err(Error::format(path, "no RGB converter"));
    };
    let mut rgb = ff::frame::Video::empty();
    scaler
        .run(frame, &mut rgb)
        .map_err(Error::ffmpeg("converting to RGB", path))?;
    let (w, h) = (w as usize, h as usize);
    let stride = rgb.stride(0);
    let plane = rgb.data(0);
    let short = || Error::format(path, "converted frame is smaller than its size");
    let data = if stride == w * 3 {
        // Rows packed end to end: the plane in one copy.
        plane.get(..h * w * 3).ok_or_else(short)?.to_vec()
    } else {
        let mut data = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            data.extend_from_slice(
                plane
                    .get(y * stride..y * stride + w * 3)
                    .ok_or_else(short)?,
            );
        }
        data
    };
    Ok(Image::new(h, w, 3, data)?)
}

/// LeRobot's `video.codec` name of `id` (PyAV's `codec.canonical_name`).
fn codec_name(id: Id) -> String {
    match id {
        Id::AV1 => "av1".into(),
        Id::H264 => "h264".into(),
        Id::HEVC => "hevc".into(),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// FFmpeg's name of a pixel format (`yuv420p`).
pub(crate) fn pixel_name(p: Pixel) -> String {
    p.descriptor()
        .map(|d| d.name().to_string())
        .unwrap_or_else(|| format!("{p:?}").to_lowercase())
}
