//! Reader throughput against the Python readers people use, timed in one run on the same
//! files: Stellar's HDF5 reader vs plain h5py reading the arrays, for the LIBERO, robomimic and
//! AgiBot World layouts, and Stellar's LeRobot reader vs LeRobot's own loader
//! (`lerobot==0.4.4`, through a torch `DataLoader` with `num_workers=2`, as LeRobot's users
//! train) on LeRobot v3.0 datasets made from the LIBERO files by `stellar import`, with PNG
//! cameras and with AV1 video cameras.
//!
//! The fixtures are made once and kept in the cache (`$STELLAR_CACHE/bench_readers/<size>/`):
//! the HDF5 files written by h5py (`datasets/hdf5/python/write_bench_fixtures.py`, scripted
//! motions in the published layouts), then the LeRobot datasets by `stellar import`. Every
//! reader reads every frame with every camera, pass after pass until MIN_SECONDS (default 5)
//! have gone by; the Python side prints its own timing (interpreter start excluded).
//!
//! ```sh
//! cargo build --release -p stellar --bin stellar --example bench_readers
//! $CARGO_TARGET_DIR/release/examples/bench_readers [DEMOS=30] [FRAMES=120] [IMAGE=128] [MIN_SECONDS=5]
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use stellar_hdf5::{Hdf5Config, Hdf5Source};
use stellar_lerobot::LeRobotDataset;

fn arg<T: std::str::FromStr>(i: usize, default: T) -> anyhow::Result<T>
where
    T::Err: std::error::Error + Send + Sync + 'static,
{
    std::env::args().nth(i).map_or(Ok(default), |a| {
        a.parse().with_context(|| format!("argument {i}: `{a}`"))
    })
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Stellar's cache folder, as `scripts/env.sh` sets it.
fn cache() -> anyhow::Result<PathBuf> {
    if let Some(c) = std::env::var_os("STELLAR_CACHE") {
        return Ok(PathBuf::from(c));
    }
    if let Some(x) = std::env::var_os("XDG_CACHE_HOME") {
        return Ok(PathBuf::from(x).join("stellar"));
    }
    let home = std::env::var_os("HOME").context("neither STELLAR_CACHE nor HOME is set")?;
    Ok(PathBuf::from(home).join(".cache").join("stellar"))
}

/// The python an environment script prints (it installs the environment the first time).
fn python_of(script: &str) -> anyhow::Result<String> {
    let out = Command::new("bash")
        .arg(repo().join("scripts").join(script))
        .output()
        .with_context(|| format!("running scripts/{script}"))?;
    if !out.status.success() {
        bail!("scripts/{script}: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8(out.stdout)?
        .lines()
        .last()
        .unwrap_or_default()
        .to_string())
}

/// What one side measured: frames of one pass, passes, frames per second over them all.
#[derive(Clone, Copy)]
struct Timing {
    frames: usize,
    passes: usize,
    fps: f64,
}

/// The timing a Python reader reports (`{"frames", "passes", "seconds", "fps"}`).
fn python_timing(python: &str, script: &Path, args: &[&str]) -> anyhow::Result<Timing> {
    let out = Command::new(python).arg(script).args(args).output()?;
    if !out.status.success() {
        bail!(
            "{}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8(out.stdout)?;
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or_default())
        .with_context(|| format!("{}: {text}", script.display()))?;
    Ok(Timing {
        frames: v["frames"].as_u64().unwrap_or_default() as usize,
        passes: v["passes"].as_u64().unwrap_or_default() as usize,
        fps: v["fps"].as_f64().unwrap_or(f64::NAN),
    })
}

/// Passes of `pass` (which returns the frames it read) until `min_seconds` have gone by.
fn timed(
    min_seconds: f64,
    mut pass: impl FnMut() -> anyhow::Result<usize>,
) -> anyhow::Result<Timing> {
    let t0 = Instant::now();
    let mut passes = 0;
    loop {
        let frames = pass()?;
        passes += 1;
        let seconds = t0.elapsed().as_secs_f64();
        if seconds >= min_seconds {
            return Ok(Timing {
                frames,
                passes,
                fps: (frames * passes) as f64 / seconds,
            });
        }
    }
}

/// One pass of Stellar's HDF5 reader over every episode: the frames read.
fn stellar_hdf5(path: &Path, cfg: &Hdf5Config) -> anyhow::Result<usize> {
    let source = Hdf5Source::open(path, cfg)?;
    let mut frames = 0;
    for episode in source {
        frames += episode?.frames.len();
    }
    Ok(frames)
}

/// One pass of Stellar's LeRobot reader over every episode (`read_episode` by position, as
/// `stellar run` reads a task's episodes): the frames read.
fn stellar_lerobot(root: &Path) -> anyhow::Result<usize> {
    let ds = LeRobotDataset::open(root)?;
    let mut frames = 0;
    for position in 0..ds.episodes().len() {
        frames += ds.read_episode(position)?.frames.len();
    }
    Ok(frames)
}

fn row(what: &str, ours: Timing, theirs: Timing, baseline: &str) -> String {
    format!(
        "| {what} | {} | {:.0} ({}) | {:.0} ({}, {baseline}) | {:.2}x |",
        ours.frames,
        ours.fps,
        ours.passes,
        theirs.fps,
        theirs.passes,
        ours.fps / theirs.fps
    )
}

/// The `stellar` binary built beside this example.
fn stellar_bin() -> anyhow::Result<PathBuf> {
    std::env::current_exe()?
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("stellar"))
        .context("locating the stellar binary")
}

/// The fixtures of this size in the cache, made first when absent: the HDF5 files by h5py,
/// then the LIBERO files as LeRobot v3.0 datasets by `stellar import` (PNG cameras; AV1
/// video cameras as LeRobot writes them).
fn fixtures(h5py: &str, demos: usize, frames: usize, image: usize) -> anyhow::Result<PathBuf> {
    let dir = cache()?
        .join("bench_readers")
        .join(format!("demos{demos}_frames{frames}_image{image}"));
    if dir.join("complete").is_file() {
        return Ok(dir);
    }
    let partial = dir.with_extension("partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial)
            .with_context(|| format!("removing {}", partial.display()))?;
    }
    std::fs::create_dir_all(&partial)?;
    eprintln!("bench_readers: writing the fixtures into {}", dir.display());
    let script = repo().join("datasets/hdf5/python/write_bench_fixtures.py");
    let status = Command::new(h5py)
        .arg(&script)
        .arg(&partial)
        .args(["--demos", &demos.to_string()])
        .args(["--frames", &frames.to_string()])
        .args(["--image-size", &image.to_string()])
        .status()?;
    if !status.success() {
        bail!("{}: failed", script.display());
    }
    let stellar = stellar_bin()?;
    let png: &[&str] = &[];
    for (name, extra) in [("libero_png", png), ("libero_av1", &["--video", "av1"])] {
        let out = Command::new(&stellar)
            .arg("import")
            .arg(partial.join("libero"))
            .arg("--out")
            .arg(partial.join(name))
            .args(extra)
            .output()
            .with_context(|| format!("running {}", stellar.display()))?;
        if !out.status.success() {
            bail!("stellar import: {}", String::from_utf8_lossy(&out.stderr));
        }
    }
    std::fs::write(partial.join("complete"), "")?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::rename(&partial, &dir)?;
    Ok(dir)
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() -> anyhow::Result<()> {
    let (demos, frames, image) = (arg(1, 30usize)?, arg(2, 120usize)?, arg(3, 128usize)?);
    let min_seconds: f64 = arg(4, 5.0)?;
    let h5py = python_of("hdf5-env.sh")?;
    let lerobot = python_of("lerobot-env.sh")?;
    let dir = fixtures(&h5py, demos, frames, image)?;
    let load_before = load();
    let secs = min_seconds.to_string();
    let bench_h5py = repo().join("datasets/hdf5/python/bench_h5py.py");
    let mut rows = Vec::new();
    for (what, path, kind) in [
        (
            "LIBERO HDF5 (2 raw cameras)",
            dir.join("libero"),
            "robomimic",
        ),
        (
            "robomimic HDF5 (gzip images)",
            dir.join("robomimic"),
            "robomimic",
        ),
        ("AgiBot World HDF5 (proprio)", dir.join("agibot"), "agibot"),
    ] {
        // h5py reads AgiBot World's proprio_stats.h5 only: so does Stellar here.
        let cfg = if kind == "agibot" {
            Hdf5Config::default().without_cameras()
        } else {
            Hdf5Config::default()
        };
        let ours = timed(min_seconds, || stellar_hdf5(&path, &cfg))?;
        let theirs = python_timing(
            &h5py,
            &bench_h5py,
            &[kind, &path.display().to_string(), &secs],
        )?;
        if ours.frames != theirs.frames {
            bail!(
                "{what}: Stellar read {} frames, h5py {}",
                ours.frames,
                theirs.frames
            );
        }
        rows.push(row(what, ours, theirs, "h5py"));
    }
    for (what, name) in [
        ("LeRobot v3.0 (2 PNG cameras)", "libero_png"),
        ("LeRobot v3.0 (2 AV1 video cameras)", "libero_av1"),
    ] {
        let root = dir.join(name);
        let ours = timed(min_seconds, || stellar_lerobot(&root))?;
        let theirs = python_timing(
            &lerobot,
            &repo().join("datasets/lerobot/python/bench_lerobot.py"),
            &[&root.display().to_string(), &secs],
        )?;
        if ours.frames != theirs.frames {
            bail!(
                "{what}: Stellar read {} frames, lerobot {}",
                ours.frames,
                theirs.frames
            );
        }
        rows.push(row(what, ours, theirs, "lerobot 0.4.4, 2 workers"));
    }

    println!(
        "bench_readers: {demos} demos per LIBERO task, {frames}+ frames, {image}x{image} images, \
         at least {min_seconds} s per side; load average {load_before} before, {} after",
        load()
    );
    println!("| data | frames | Stellar frames/s (passes) | Python frames/s (passes) | ratio |");
    println!("|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    Ok(())
}
