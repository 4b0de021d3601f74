//! Benchmarks of the simulator server, the demonstration export and the LeRobot reader.
//!
//! Usage: `cargo run -p stellar-sim --example bench_sim -- [TASKS] [EPISODES]`
//! (default: the first 3 CW10 tasks, 5 episodes each). Needs `$STELLAR_VENV` (Meta-World,
//! pyarrow, PIL). Prints, for a CW10 subset, export time and size per task state-only and with
//! two 64x64 cameras, extrapolated to CW10 x 50 demos; server steps per second with and
//! without images (single steps and 10-action chunks); and reader throughput in frames per
//! second, Rust vs pyarrow + PIL (`datasets/lerobot/python/bench_read.py`) on the same files.

use std::path::Path;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result};
use stellar_data::{Environment, ResetRequest};
use stellar_lerobot::LeRobotDataset;
use stellar_sim::{CW10, ExportConfig, SimClient, SimConfig, export_demos};

fn export(out: &Path, tasks: usize, episodes: usize, images: bool) -> Result<(f64, u64, usize)> {
    let mut cfg = ExportConfig::cw10(out, episodes);
    cfg.tasks.truncate(tasks);
    if !images {
        cfg.sim = SimConfig::metaworld().state_only();
    }
    let r = export_demos(&cfg, &mut |_| {})?;
    let label = if images { "2 cameras" } else { "state only" };
    for t in &r.tasks {
        println!(
            "  {label:<10} {:<22} {:>3} demos {:>6} frames {:>7.2} s  expert success {:.2}",
            t.task,
            t.episodes,
            t.frames,
            t.seconds,
            t.success_rate()
        );
    }
    Ok((r.seconds, r.summary.bytes, r.summary.frames))
}

fn steps_per_second(images: bool, chunk: usize) -> Result<f64> {
    let cfg = if images {
        SimConfig::metaworld()
    } else {
        SimConfig::metaworld().state_only()
    };
    let mut env = SimClient::spawn(&cfg)?;
    let mut steps = 0usize;
    let t = Instant::now();
    for seed in 0..4 {
        env.reset(&ResetRequest::seeded("reach-v3", seed))?;
        // Small circular motions: never succeed early, so every chunk runs fully.
        let mut i = 0usize;
        while i + chunk <= 400 {
            let acts: Vec<Vec<f32>> = (i..i + chunk)
                .map(|k| {
                    let a = k as f32 * 0.05;
                    vec![0.3 * a.cos(), 0.3 * a.sin(), 0.0, 0.0]
                })
                .collect();
            let out = env.step_chunk(&acts)?;
            steps += out.executed;
            i += chunk;
            if out.done {
                break;
            }
        }
    }
    let sps = steps as f64 / t.elapsed().as_secs_f64();
    env.close()?;
    Ok(sps)
}

fn rust_read(root: &Path) -> Result<f64> {
    let t = Instant::now();
    let mut frames = 0usize;
    for ep in LeRobotDataset::open(root)?.stream() {
        frames += ep?.len();
    }
    Ok(frames as f64 / t.elapsed().as_secs_f64())
}

fn python_read(root: &Path) -> Result<f64> {
    let py = stellar_sim::default_python();
    let script = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("../lerobot/python/bench_read.py");
    let out = Command::new(py).arg(script).arg(root).output()?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("bench_read.py: {}", String::from_utf8_lossy(&out.stderr)))?;
    v["fps"].as_f64().context("fps")
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let tasks: usize = args.get(1).map_or(Ok(3), |s| s.parse())?;
    let episodes: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
    let tasks = tasks.clamp(1, CW10.len());
    let dir = tempfile::tempdir()?;
    println!("export: first {tasks} CW10 tasks x {episodes} demos (debug profile, opt-level 1/2)");
    let (ts, bs, fs) = export(&dir.path().join("state"), tasks, episodes, false)?;
    let (ti, bi, fi) = export(&dir.path().join("images"), tasks, episodes, true)?;
    let scale = (CW10.len() * 50) as f64 / (tasks * episodes) as f64;
    for (label, t, b, f) in [("state only", ts, bs, fs), ("2 cameras 64x64", ti, bi, fi)] {
        println!(
            "  {label:<16} {f:>6} frames {t:>7.1} s {:>8.2} MB -> CW10 x 50 (extrapolated x{scale:.1}): ~{:.1} min, ~{:.0} MB",
            b as f64 / 1e6,
            t * scale / 60.0,
            b as f64 * scale / 1e6
        );
    }
    println!("server steps per second (reach-v3, one request per chunk):");
    for images in [false, true] {
        for chunk in [1, 10] {
            let sps = steps_per_second(images, chunk)?;
            let label = if images {
                "2 cameras 64x64"
            } else {
                "state only"
            };
            println!("  {label:<16} chunk {chunk:>2}: {sps:>8.0} steps/s");
        }
    }
    println!("reader throughput (same files):");
    for (label, sub) in [("state only", "state"), ("2 cameras 64x64", "images")] {
        let root = dir.path().join(sub);
        let r = rust_read(&root)?;
        let p = python_read(&root)?;
        println!(
            "  {label:<16} Rust {r:>9.0} frames/s   pyarrow+PIL {p:>9.0} frames/s   ratio {:.2}x",
            r / p
        );
    }
    Ok(())
}
