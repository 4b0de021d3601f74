//! Decoding speed: Stellar's decoder (`VideoReader`, FFmpeg's libraries through ffmpeg-next)
//! and PyAV (lerobot's, from `scripts/lerobot-env.sh`) decode every frame of the same file to
//! RGB, in the same run; prints frames/s for both and the ratio (best of REPEATS each).
//!
//! Data: FILE, any video (a LeRobot dataset's `videos/<key>/chunk-000/file-000.mp4`); without
//! one, a 256x256, 600-frame AV1 file of the test pattern encoded with LeRobot's settings.
//!
//! ```sh
//! cargo run --release -p stellar-video --example bench_video -- [FILE] [REPEATS]
//! ```

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use stellar_video::pattern::pattern;
use stellar_video::{EncoderSettings, VideoEncoder, VideoReader, probe};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let repeats: usize = args.get(1).map_or(Ok(3), |r| r.parse())?;
    let tmp = tempfile::tempdir()?;
    let file = match args.first() {
        Some(f) => PathBuf::from(f),
        None => {
            let f = tmp.path().join("pattern_256_av1.mp4");
            let mut enc = VideoEncoder::create(&f, 256, 256, 30, &EncoderSettings::lerobot())?;
            let started = Instant::now();
            let frames: Vec<_> = (0..600).map(|t| pattern(t / 100, t % 100, 256)).collect();
            enc.push_all(&frames)?;
            enc.finish()?;
            eprintln!(
                "encoded {} (600 frames, 256x256, AV1 crf 30 g 2) in {:.2} s",
                f.display(),
                started.elapsed().as_secs_f64()
            );
            f
        }
    };
    let info = probe(&file)?;
    println!(
        "file: {} ({} {}x{} {}, {} frames declared)",
        file.display(),
        info.codec,
        info.width,
        info.height,
        info.pix_fmt,
        info.frames
    );

    let mut best = f64::INFINITY;
    let mut frames = 0;
    for _ in 0..repeats {
        let started = Instant::now();
        let mut r = VideoReader::open(&file)?;
        frames = r.decode_all()?.len();
        best = best.min(started.elapsed().as_secs_f64());
    }
    let ours = frames as f64 / best;
    println!(
        "stellar-video ({}, frame threads, thread_count 0 = one per core): {frames} frames in {best:.3} s = {ours:.0} frames/s",
        info.decoder
    );

    let env = Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scripts/lerobot-env.sh"
        ))
        .output()
        .context("running scripts/lerobot-env.sh")?;
    if !env.status.success() {
        bail!(
            "scripts/lerobot-env.sh failed: {}",
            String::from_utf8_lossy(&env.stderr)
        );
    }
    let python = String::from_utf8_lossy(&env.stdout).trim().to_string();
    let out = Command::new(&python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/python/bench_pyav.py"))
        .arg(&file)
        .arg(repeats.to_string())
        .output()
        .context("running bench_pyav.py")?;
    if !out.status.success() {
        bail!(
            "bench_pyav.py failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let py: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .with_context(|| format!("bench_pyav.py printed {stdout}"))?;
    let theirs = py["fps"].as_f64().unwrap_or(f64::NAN);
    println!(
        "PyAV {} ({}, thread_count {}, thread_type {}): {} frames in {:.3} s = {theirs:.0} frames/s",
        py["pyav"].as_str().unwrap_or("?"),
        py["decoder"].as_str().unwrap_or("?"),
        py["thread_count"],
        py["thread_type"].as_str().unwrap_or("?"),
        py["frames"],
        py["seconds"].as_f64().unwrap_or(f64::NAN)
    );
    println!("ratio stellar / PyAV: {:.2}", ours / theirs);
    if py["frames"].as_u64() != Some(frames as u64) {
        bail!(
            "the decoders disagree on the frame count: {frames} vs {}",
            py["frames"]
        );
    }
    Ok(())
}
