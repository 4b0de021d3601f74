//! The decoder on videos an independent tool wrote: the ffmpeg CLI (Debian's, which
//! `scripts/video-env.sh` installs) encodes the moving test pattern with LeRobot's settings
//! (AV1 through libsvtav1, and H.264 / HEVC with libx264 / libx265; yuv420p, g=2, crf=30), and
//! every decoded frame must be within 30 dB PSNR of its source and closer to it than to its
//! neighbours, at the presentation time `i / fps`. Damaged files and timestamps the file lacks
//! are errors naming the file.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail, ensure};
use stellar_data::Image;
use stellar_video::pattern::pattern;
use stellar_video::{Error, VideoReader, probe, psnr};

const FPS: u32 = 15;
const SIZE: usize = 64;
const FRAMES: usize = 30;

fn source_frames() -> Vec<Image> {
    (0..FRAMES).map(|t| pattern(0, t, SIZE)).collect()
}

/// Encodes `frames` with the ffmpeg CLI into `out` (`+faststart`: the index first, as LeRobot's
/// PyAV-written files have it).
fn ffmpeg_encode(frames: &[Image], codec_args: &[&str], out: &Path) -> Result<()> {
    let size = format!("{SIZE}x{SIZE}");
    let fps = FPS.to_string();
    let mut child = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo"])
        .args(["-pix_fmt", "rgb24", "-s", &size, "-r", &fps, "-i", "-"])
        .args(codec_args)
        .args(["-pix_fmt", "yuv420p", "-g", "2", "-movflags", "+faststart"])
        .arg(out)
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("running ffmpeg (scripts/video-env.sh installs it)")?;
    {
        let stdin = child.stdin.as_mut().context("ffmpeg stdin")?;
        for f in frames {
            stdin.write_all(f.data())?;
        }
    }
    let out_ = child.wait_with_output()?;
    ensure!(
        out_.status.success(),
        "ffmpeg failed: {}",
        String::from_utf8_lossy(&out_.stderr)
    );
    Ok(())
}

const AV1: &[&str] = &["-c:v", "libsvtav1", "-crf", "30", "-preset", "12"];
const H264: &[&str] = &["-c:v", "libx264", "-crf", "30"];
const HEVC: &[&str] = &[
    "-c:v",
    "libx265",
    "-crf",
    "30",
    "-x265-params",
    "log-level=error",
];

/// Every decoded frame: at `i / fps`, ≥ 30 dB from its source and nearer to it than to its
/// neighbours. Returns the lowest PSNR.
fn check_fidelity(path: &Path, codec: &str) -> Result<f64> {
    let src = source_frames();
    let info = probe(path)?;
    assert_eq!((info.width, info.height), (SIZE, SIZE));
    assert_eq!(info.codec, codec);
    assert_eq!(info.pix_fmt, "yuv420p");
    assert!((info.fps - f64::from(FPS)).abs() < 1e-9, "{info:?}");
    let decoded = VideoReader::open(path)?.decode_all()?;
    assert_eq!(decoded.len(), FRAMES, "{}", path.display());
    let mut worst = f64::INFINITY;
    for (i, f) in decoded.iter().enumerate() {
        let want = i as f64 / f64::from(FPS);
        assert!((f.pts - want).abs() < 1e-6, "frame {i} at {} s", f.pts);
        let own = psnr(&f.image, &src[i]);
        assert!(own >= 30.0, "{codec} frame {i}: {own:.2} dB");
        for j in [i.wrapping_sub(1), i + 1] {
            if let Some(n) = src.get(j) {
                let other = psnr(&f.image, n);
                assert!(
                    own > other,
                    "{codec} frame {i}: {own:.2} dB to its source, {other:.2} dB to frame {j}"
                );
            }
        }
        worst = worst.min(own);
    }
    eprintln!("{codec}: {FRAMES} frames, lowest PSNR {worst:.2} dB");
    Ok(worst)
}

fn encoded(codec_args: &[&str], name: &str) -> Result<(tempfile::TempDir, PathBuf)> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join(name);
    ffmpeg_encode(&source_frames(), codec_args, &path)?;
    Ok((dir, path))
}

#[test]
fn av1_from_ffmpeg_svtav1_decodes_every_frame() -> Result<()> {
    let (_d, p) = encoded(AV1, "av1.mp4")?;
    assert_eq!(probe(&p)?.decoder, "libdav1d");
    check_fidelity(&p, "av1")?;
    Ok(())
}

#[test]
fn h264_from_ffmpeg_x264_decodes_every_frame() -> Result<()> {
    let (_d, p) = encoded(H264, "h264.mp4")?;
    check_fidelity(&p, "h264")?;
    Ok(())
}

#[test]
fn hevc_from_ffmpeg_x265_decodes_every_frame() -> Result<()> {
    let (_d, p) = encoded(HEVC, "hevc.mp4")?;
    check_fidelity(&p, "hevc")?;
    Ok(())
}

#[test]
fn frames_at_picks_the_nearest_frame_within_the_tolerance() -> Result<()> {
    let (_d, p) = encoded(AV1, "av1.mp4")?;
    let src = source_frames();
    let mut r = VideoReader::open(&p)?;
    let all = r.decode_all()?;
    // Out of order, repeated, and a little off the exact times: each gets the nearest frame.
    let dt = 1.0 / f64::from(FPS);
    let at = [7.0 * dt + 3e-5, 2.0 * dt - 3e-5, 7.0 * dt, 29.0 * dt];
    let got = r.frames_at(&at, 1e-4)?;
    for (img, i) in got.iter().zip([7, 2, 7, 29]) {
        assert_eq!(img.data(), all[i].image.data(), "query for frame {i}");
        assert!(psnr(img, &src[i]) >= 30.0);
    }
    // Half way between two frames is beyond the tolerance.
    match r.frames_at(&[7.5 * dt], 1e-4) {
        Err(Error::Timestamp {
            path, timestamp, ..
        }) => {
            assert_eq!(path, p);
            assert!((timestamp - 7.5 * dt).abs() < 1e-12);
        }
        other => bail!("expected a timestamp error, got {other:?}"),
    }
    // Past the end of the file.
    let err = r
        .frames_at(&[FRAMES as f64 * dt], 1e-4)
        .err()
        .context("past the end")?;
    let msg = err.to_string();
    assert!(
        matches!(err, Error::Timestamp { .. }) && msg.contains(&p.display().to_string()),
        "{msg}"
    );
    // A window in the middle decodes just its frames (seek to the keyframe before).
    let mid = r.decode_range(10.0 * dt, 14.0 * dt)?;
    assert_eq!(mid.len(), 5);
    assert_eq!(mid[0].image.data(), all[10].image.data());
    Ok(())
}

#[test]
fn missing_empty_and_non_video_files_are_errors_naming_the_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let missing = dir.path().join("missing.mp4");
    let e = VideoReader::open(&missing)
        .err()
        .context("missing file opened")?;
    assert!(e.to_string().contains("missing.mp4"), "{e}");
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video at all, just some bytes")?;
    let e = VideoReader::open(&junk).err().context("junk opened")?;
    assert!(
        matches!(e, Error::Ffmpeg { .. }) && e.to_string().contains("junk.mp4"),
        "{e}"
    );
    let empty = dir.path().join("empty.mp4");
    std::fs::write(&empty, b"")?;
    let e = VideoReader::open(&empty)
        .err()
        .context("empty file opened")?;
    assert!(e.to_string().contains("empty.mp4"), "{e}");
    Ok(())
}

#[test]
fn truncated_video_is_an_error_naming_the_file() -> Result<()> {
    let (dir, p) = encoded(AV1, "av1.mp4")?;
    let bytes = std::fs::read(&p)?;
    let cut = dir.path().join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3])?;
    // The index (at the front) still lists every frame; the last third of the data is gone.
    let mut r = VideoReader::open(&cut)?;
    let dt = 1.0 / f64::from(FPS);
    let first = r.frames_at(&[0.0], 1e-4)?;
    assert!(psnr(&first[0], &source_frames()[0]) >= 30.0);
    let last = (FRAMES - 1) as f64 * dt;
    let e = r
        .frames_at(&[last], 1e-4)
        .err()
        .context("truncated file read to its end")?;
    assert!(e.to_string().contains("cut.mp4"), "{e}");
    // Cut inside the index: the file does not open.
    let head = dir.path().join("head.mp4");
    std::fs::write(&head, &bytes[..200])?;
    let e = VideoReader::open(&head)
        .err()
        .context("a cut index opened")?;
    assert!(e.to_string().contains("head.mp4"), "{e}");
    Ok(())
}

#[test]
fn corrupt_video_data_is_an_error_naming_the_file() -> Result<()> {
    let (dir, p) = encoded(AV1, "av1.mp4")?;
    let mut bytes = std::fs::read(&p)?;
    // Overwrite the middle of the frame data with a byte pattern no AV1 stream contains.
    let n = bytes.len();
    for b in &mut bytes[n / 3..n * 2 / 3] {
        *b = 0xff;
    }
    let bad = dir.path().join("bad.mp4");
    std::fs::write(&bad, &bytes)?;
    let e = VideoReader::open(&bad)
        .and_then(|mut r| r.decode_all())
        .err()
        .context("corrupt data decoded without an error")?;
    assert!(e.to_string().contains("bad.mp4"), "{e}");
    Ok(())
}

#[test]
fn frames_the_encoder_cannot_take_are_errors_naming_the_file_and_the_size() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("small.mp4");
    let lerobot = stellar_video::EncoderSettings::lerobot();
    // SVT-AV1's minimum, and yuv420p's even sizes.
    for (w, h, says) in [(32, 32, "at least 64x64"), (65, 64, "even")] {
        let err = match stellar_video::VideoEncoder::create(&path, w, h, FPS, &lerobot) {
            Err(e) => e.to_string(),
            Ok(_) => bail!("{w}x{h} was accepted"),
        };
        ensure!(err.contains(says) && err.contains("small.mp4"), "{err}");
        ensure!(err.contains(&format!("{w}x{h}")), "{err}");
    }
    Ok(())
}
