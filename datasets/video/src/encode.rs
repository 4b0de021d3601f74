//! Encoding: RGB images to an MP4 video stream, frame `i` at presentation time `i / fps`.

use std::path::{Path, PathBuf};

use ff::format::Pixel;
use ff::software::scaling;
use ffmpeg_next as ff;
use stellar_data::Image;

use crate::decode::{is_drained, pixel_name};
use crate::error::{Error, Result};
use crate::ffmpeg_init::init;

/// Video codec of an encoded camera stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    /// AV1 through SVT-AV1 (`libsvtav1`), LeRobot's default.
    Av1,
    /// H.264 through `libx264`.
    H264,
    /// HEVC through `libx265`.
    Hevc,
}

impl Codec {
    /// The FFmpeg encoder used.
    pub fn encoder_name(self) -> &'static str {
        match self {
            Self::Av1 => "libsvtav1",
            Self::H264 => "libx264",
            Self::Hevc => "libx265",
        }
    }

    /// LeRobot's `video.codec` name (`av1`, `h264`, `hevc`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Av1 => "av1",
            Self::H264 => "h264",
            Self::Hevc => "hevc",
        }
    }

    /// Parses `av1`, `h264` or `hevc` (also `libsvtav1`, `libx264`, `libx265`, `h265`).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "av1" | "libsvtav1" => Self::Av1,
            "h264" | "libx264" => Self::H264,
            "hevc" | "h265" | "libx265" => Self::Hevc,
            _ => return None,
        })
    }
}

/// How frames are encoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EncoderSettings {
    /// Codec.
    pub codec: Codec,
    /// Constant rate factor (lower: better quality, larger files).
    pub crf: u32,
    /// Keyframe interval in frames (LeRobot: 2, so any frame decodes after at most one other).
    pub gop: u32,
    /// Encoder speed preset (SVT-AV1: 0-13, LeRobot uses 12; x264 / x265: unused here).
    pub preset: Option<u32>,
}

impl EncoderSettings {
    /// LeRobot's `encode_video_frames` defaults: `libsvtav1`, `yuv420p`, `g=2`, `crf=30`,
    /// `preset=12`.
    pub fn lerobot() -> Self {
        Self {
            codec: Codec::Av1,
            crf: 30,
            gop: 2,
            preset: Some(12),
        }
    }

    /// LeRobot's defaults with another codec.
    pub fn with_codec(codec: Codec) -> Self {
        Self {
            codec,
            preset: (codec == Codec::Av1).then_some(12),
            ..Self::lerobot()
        }
    }
}

/// An MP4 file being written. Frames go in by [`push`](Self::push); [`finish`](Self::finish)
/// flushes the encoder and writes the trailer (a file never finished is not playable).
pub struct VideoEncoder {
    path: PathBuf,
    output: ff::format::context::Output,
    encoder: ff::encoder::Video,
    width: usize,
    height: usize,
    /// Encoder time base (1 / fps) and the stream's, which the muxer may change.
    enc_tb: ff::Rational,
    stream_tb: ff::Rational,
    frames: usize,
}

/// The pixel format LeRobot writes (every decoder reads it).
const PIX_FMT: Pixel = Pixel::YUV420P;

impl VideoEncoder {
    /// Creates the MP4 file `path` (container MP4 whatever its extension, so a temporary name
    /// works) for `width x height` RGB frames at `fps`.
    pub fn create(
        path: impl AsRef<Path>,
        width: usize,
        height: usize,
        fps: u32,
        settings: &EncoderSettings,
    ) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        init().map_err(Error::ffmpeg("initialising FFmpeg", &path))?;
        if fps == 0 || width == 0 || height == 0 || width % 2 == 1 || height % 2 == 1 {
            return Err(Error::format(
                &path,
                format!(
                    "cannot encode {width}x{height} at {fps} fps: sizes must be even and positive (yuv420p), fps positive"
                ),
            ));
        }
        let name = settings.codec.encoder_name();
        // SVT-AV1 (LeRobot's AV1 encoder) refuses frames under 64x64 with a bare EINVAL.
        if name == "libsvtav1" && (width < 64 || height < 64) {
            return Err(Error::format(
                &path,
                format!(
                    "cannot encode {width}x{height} with libsvtav1: AV1 frames must be at least 64x64 (store smaller cameras as images, or as h264)"
                ),
            ));
        }
        let codec = ff::encoder::find_by_name(name).ok_or_else(|| {
            Error::format(
                &path,
                format!("this FFmpeg has no {name} encoder (see scripts/video-env.sh)"),
            )
        })?;
        let mut output =
            ff::format::output_as(&path, "mp4").map_err(Error::ffmpeg("creating video", &path))?;
        let global_header = output
            .format()
            .flags()
            .contains(ff::format::Flags::GLOBAL_HEADER);
        let enc_tb = ff::Rational::new(1, fps as i32);
        let mut ctx = ff::codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()
            .map_err(Error::ffmpeg("creating encoder", &path))?;
        ctx.set_width(width as u32);
        ctx.set_height(height as u32);
        ctx.set_format(PIX_FMT);
        ctx.set_time_base(enc_tb);
        ctx.set_frame_rate(Some(ff::Rational::new(fps as i32, 1)));
        ctx.set_gop(settings.gop);
        if global_header {
            ctx.set_flags(ff::codec::Flags::GLOBAL_HEADER);
        }
        let mut opts = ff::Dictionary::new();
        opts.set("crf", &settings.crf.to_string());
        if let Some(p) = settings.preset {
            opts.set("preset", &p.to_string());
        }
        let encoder = ctx
            .open_as_with(codec, opts)
            .map_err(Error::ffmpeg("opening encoder", &path))?;
        {
            let mut stream = output
                .add_stream(codec)
                .map_err(Error::ffmpeg("adding video stream", &path))?;
            stream.set_parameters(&encoder);
            stream.set_time_base(enc_tb);
        }
        output
            .write_header()
            .map_err(Error::ffmpeg("writing video header", &path))?;
        let stream_tb = output
            .stream(0)
            .map(|s| s.time_base())
            .ok_or_else(|| Error::format(&path, "the muxer lost the video stream"))?;
        Ok(Self {
            path,
            output,
            encoder,
            width,
            height,
            enc_tb,
            stream_tb,
            frames: 0,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames pushed so far; the next frame's presentation time is `frames() / fps`.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The pixel format written (`yuv420p`).
    pub fn pix_fmt(&self) -> String {
        pixel_name(PIX_FMT)
    }

    /// Encodes one RGB frame (`height x width x 3`, as the encoder was created).
    pub fn push(&mut self, image: &Image) -> Result<()> {
        self.push_all(std::iter::once(image))
    }

    /// Encodes RGB frames in order. One call per episode amortises the colour converter,
    /// which lives for one call (FFmpeg's scaling context is not `Send`; an encoder is).
    pub fn push_all<'a>(&mut self, images: impl IntoIterator<Item = &'a Image>) -> Result<()> {
        let (w, h) = (self.width as u32, self.height as u32);
        let mut scaler =
            scaling::Context::get(Pixel::RGB24, w, h, PIX_FMT, w, h, scaling::Flags::BILINEAR)
                .map_err(Error::ffmpeg("creating RGB converter", &self.path))?;
        let mut rgb = ff::frame::Video::new(Pixel::RGB24, w, h);
        for image in images {
            if image.shape() != [self.height, self.width, 3] {
                return Err(Error::format(
                    &self.path,
                    format!(
                        "frame {} is {:?}, the video is {}x{}x3",
                        self.frames,
                        image.shape(),
                        self.height,
                        self.width
                    ),
                ));
            }
            let stride = rgb.stride(0);
            let row = self.width * 3;
            let plane = rgb.data_mut(0);
            for (y, src) in image.data().chunks_exact(row).enumerate() {
                if let Some(dst) = plane.get_mut(y * stride..y * stride + row) {
                    dst.copy_from_slice(src);
                }
            }
            let mut yuv = ff::frame::Video::empty();
            scaler
                .run(&rgb, &mut yuv)
                .map_err(Error::ffmpeg("converting to yuv420p", &self.path))?;
            yuv.set_pts(Some(self.frames as i64));
            self.encoder
                .send_frame(&yuv)
                .map_err(Error::ffmpeg("encoding video", &self.path))?;
            self.frames += 1;
            self.write_packets()?;
        }
        Ok(())
    }

    /// Flushes the encoder, writes the trailer and returns the number of frames written.
    pub fn finish(mut self) -> Result<usize> {
        self.encoder
            .send_eof()
            .map_err(Error::ffmpeg("encoding video", &self.path))?;
        self.write_packets()?;
        self.output
            .write_trailer()
            .map_err(Error::ffmpeg("writing video trailer", &self.path))?;
        Ok(self.frames)
    }

    fn write_packets(&mut self) -> Result<()> {
        let mut packet = ff::Packet::empty();
        loop {
            match self.encoder.receive_packet(&mut packet) {
                Ok(()) => {
                    packet.set_stream(0);
                    // One frame long: without it the MP4 muxer's edit list ends at the last
                    // packet's start, and with B-frames (x264) that cuts the last frame off.
                    packet.set_duration(1);
                    packet.rescale_ts(self.enc_tb, self.stream_tb);
                    packet
                        .write_interleaved(&mut self.output)
                        .map_err(Error::ffmpeg("writing video", &self.path))?;
                }
                Err(e) if is_drained(&e) => return Ok(()),
                Err(e) => {
                    return Err(Error::Ffmpeg {
                        action: "encoding video",
                        path: self.path.clone(),
                        source: e,
                    });
                }
            }
        }
    }
}
