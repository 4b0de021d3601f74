//! Reader throughput against the Python readers people use, timed in one run on the same
//! files: Stellar's HDF5 reader vs h5py for the LIBERO, robomimic and AgiBot World layouts, and
//! Stellar's LeRobot reader vs LeRobot's own loader (`lerobot==0.4.4`) on LeRobot v3.0 datasets
//! made from the LIBERO files by `stellar import`, with PNG cameras and with AV1 video cameras.
//!
//! The HDF5 files are written by h5py (`datasets/hdf5/python/write_fixtures.py`, scripted
//! motions in the published layouts) into a temporary folder. Every reader reads every frame
//! with every camera; the Python side prints its own timing (interpreter start excluded).
//!
//! ```sh
//! cargo build -p stellar --bin stellar --example bench_readers
//! $CARGO_TARGET_DIR/debug/examples/bench_readers [DEMOS=9] [FRAMES=60] [IMAGE=128]
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use stellar_hdf5::{Hdf5Config, Hdf5Source};
use stellar_lerobot::LeRobotDataset;

fn arg(i: usize, default: usize) -> anyhow::Result<usize> {
    std::env::args().nth(i).map_or(Ok(default), |a| {
        a.parse().with_context(|| format!("argument {i}: `{a}`"))
    })
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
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

/// Frames per second a Python reader reports (`{"frames", "seconds", "fps"}`).
fn python_fps(python: &str, script: &Path, args: &[&str]) -> anyhow::Result<(usize, f64)> {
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
    Ok((
        v["frames"].as_u64().unwrap_or_default() as usize,
        v["fps"].as_f64().unwrap_or(f64::NAN),
    ))
}

/// Stellar's HDF5 reader over every episode: (frames, frames/s).
fn stellar_hdf5(path: &Path, cfg: &Hdf5Config) -> anyhow::Result<(usize, f64)> {
    let t0 = Instant::now();
    let source = Hdf5Source::open(path, cfg)?;
    let mut frames = 0;
    for episode in source {
        frames += episode?.frames.len();
    }
    Ok((frames, frames as f64 / t0.elapsed().as_secs_f64()))
}

/// Stellar's LeRobot reader over every episode: (frames, frames/s).
fn stellar_lerobot(root: &Path) -> anyhow::Result<(usize, f64)> {
    let t0 = Instant::now();
    let ds = LeRobotDataset::open(root)?;
    let mut frames = 0;
    for position in 0..ds.episodes().len() {
        frames += ds.read_episode(position)?.frames.len();
    }
    Ok((frames, frames as f64 / t0.elapsed().as_secs_f64()))
}

fn row(what: &str, ours: (usize, f64), theirs: (usize, f64), baseline: &str) -> String {
    format!(
        "| {what} | {} | {:.0} | {:.0} ({baseline}) | {:.2}x |",
        ours.0,
        ours.1,
        theirs.1,
        ours.1 / theirs.1
    )
}

fn main() -> anyhow::Result<()> {
    let (demos, frames, image) = (arg(1, 9)?, arg(2, 60)?, arg(3, 128)?);
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path();
    let h5py = python_of("hdf5-env.sh")?;
    let fixtures = repo().join("datasets/hdf5/python/write_fixtures.py");
    let status = Command::new(&h5py)
        .arg(&fixtures)
        .arg(dir)
        .args([
            "--demos",
            &demos.to_string(),
            "--frames",
            &frames.to_string(),
        ])
        .args(["--image-size", &image.to_string()])
        .status()?;
    if !status.success() {
        bail!("{}: failed", fixtures.display());
    }
    let bench_h5py = repo().join("datasets/hdf5/python/bench_h5py.py");
    let mut rows = Vec::new();
    for (what, path, kind) in [
        ("LIBERO HDF5 (2 cameras)", dir.join("libero"), "robomimic"),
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
        let ours = stellar_hdf5(&path, &cfg)?;
        let theirs = python_fps(&h5py, &bench_h5py, &[kind, &path.display().to_string()])?;
        if ours.0 != theirs.0 {
            bail!("{what}: Stellar read {} frames, h5py {}", ours.0, theirs.0);
        }
        rows.push(row(what, ours, theirs, "h5py"));
    }

    // The LIBERO files as LeRobot v3.0 datasets (PNG cameras; AV1 video cameras as LeRobot
    // writes them), read by both loaders.
    let stellar_bin = std::env::current_exe()?
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("stellar"))
        .context("locating the stellar binary")?;
    let lerobot = python_of("lerobot-env.sh")?;
    let png: &[&str] = &[];
    for (what, name, extra) in [
        ("LeRobot v3.0 (2 PNG cameras)", "libero_png", png),
        (
            "LeRobot v3.0 (2 AV1 video cameras)",
            "libero_av1",
            &["--video", "av1"],
        ),
    ] {
        let root = dir.join(name);
        let out = Command::new(&stellar_bin)
            .arg("import")
            .arg(dir.join("libero"))
            .arg("--out")
            .arg(&root)
            .args(extra)
            .output()
            .with_context(|| format!("running {}", stellar_bin.display()))?;
        if !out.status.success() {
            bail!("stellar import: {}", String::from_utf8_lossy(&out.stderr));
        }
        let ours = stellar_lerobot(&root)?;
        let theirs = python_fps(
            &lerobot,
            &repo().join("datasets/lerobot/python/bench_lerobot.py"),
            &[&root.display().to_string()],
        )?;
        if ours.0 != theirs.0 {
            bail!(
                "{what}: Stellar read {} frames, lerobot {}",
                ours.0,
                theirs.0
            );
        }
        rows.push(row(what, ours, theirs, "lerobot 0.4.4"));
    }

    println!(
        "bench_readers: {demos} demos per LIBERO task, {frames}+ frames, {image}x{image} images"
    );
    println!("| data | frames | Stellar frames/s | Python frames/s | ratio |");
    println!("|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    Ok(())
}
