//! `stellar fleet-sim`: a simulated fleet uploading to `stellar serve`.
//!
//! N robot clients run at once, each with its own Meta-World server; each records scripted-
//! expert demonstrations as ROS 2 MCAP (the robot sink's log) and uploads them with its token,
//! retrying while the service is unreachable. The fleet works task after task: episode e of
//! task t is robot `(t * E + e) % N`'s, with configuration seeds
//! `seed + 1_000_000 * t + 1_000 * e + attempt` (an unsuccessful expert attempt is retried with
//! the next), and every robot finishes its share of a task before any starts the next, so the
//! dataset's task order is the list's. Beside each recording the client writes what it recorded
//! (`<record-dir>/<robot>/t<t>-e<e>.json`: id, instruction, state and action rows) for checks.

use std::path::PathBuf;
use std::sync::{Arc, Barrier};

use anyhow::{Context, bail};
use serde::Serialize;
use stellar_data::{Environment, ResetRequest};
use stellar_sim::{SimClient, SimConfig, metaworld_action_names, metaworld_state_names};

use crate::fleet::{Uploader, record_episode};

/// Arguments of `stellar fleet-sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct FleetSimArgs {
    /// The service: `http://127.0.0.1:7878` or `https://HOST:PORT`.
    #[arg(long)]
    pub server: String,
    /// Robots as `id=token`, comma separated (one client each).
    #[arg(long, value_delimiter = ',', required = true)]
    pub robot: Vec<String>,
    /// Meta-World tasks in order, comma separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub tasks: Vec<String>,
    /// Episodes per task, across the fleet.
    #[arg(long, default_value_t = 4)]
    pub episodes_per_task: usize,
    /// Base seed of the episode configurations.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Step limit of one expert rollout.
    #[arg(long, default_value_t = 500)]
    pub max_steps: usize,
    /// Upload every k-th recording twice (a retry after a lost acknowledgement); 0: never.
    #[arg(long, default_value_t = 0)]
    pub duplicate_every: usize,
    /// Where the recordings and what was recorded go.
    #[arg(long)]
    pub record_dir: PathBuf,
    /// PEM certificate to trust for HTTPS (a self-signed server).
    #[arg(long)]
    pub cacert: Option<PathBuf>,
    /// Keep retrying an upload this many seconds.
    #[arg(long, default_value_t = 120)]
    pub retry_for: u64,
}

/// What a robot recorded, written beside the recording.
#[derive(Debug, Serialize)]
struct RecordedEpisode {
    id: String,
    robot: String,
    task: String,
    instruction: String,
    seed: u64,
    state: Vec<Vec<f32>>,
    action: Vec<Vec<f32>>,
}

/// One robot's share of the work.
fn robot(
    args: &FleetSimArgs,
    index: usize,
    id: &str,
    token: &str,
    barrier: &Barrier,
) -> anyhow::Result<usize> {
    let n = args.robot.len();
    let dir = args.record_dir.join(id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut uploader = Uploader::new(&args.server, token, args.cacert.as_deref())?;
    uploader.retry_for = std::time::Duration::from_secs(args.retry_for);
    let mut sim = SimClient::spawn(&SimConfig::metaworld().state_only())
        .with_context(|| format!("robot {id}: starting its Meta-World server"))?;
    let spec = sim.spec().clone();
    let state_names = if spec.state_dim == 39 {
        metaworld_state_names()
    } else {
        (0..spec.state_dim).map(|i| format!("state_{i}")).collect()
    };
    let action_names = if spec.action_dim == 4 {
        metaworld_action_names()
    } else {
        (0..spec.action_dim)
            .map(|i| format!("action_{i}"))
            .collect()
    };
    let period_ns = (1e9 / f64::from(spec.fps)).round() as u64;
    let mut uploaded = 0;
    for (t, task) in args.tasks.iter().enumerate() {
        for e in
            (0..args.episodes_per_task).filter(|e| (t * args.episodes_per_task + e) % n == index)
        {
            let mut done = false;
            for attempt in 0..20u64 {
                let seed = args.seed + 1_000_000 * t as u64 + 1_000 * e as u64 + attempt;
                let start = sim.reset(&ResetRequest::seeded(task.clone(), seed))?;
                let roll = sim.expert_rollout(args.max_steps)?;
                if !roll.success {
                    continue;
                }
                let instruction = start.task.instruction.clone();
                let path = dir.join(format!("t{t}-e{e}.mcap"));
                let bytes = record_episode(
                    &path,
                    &instruction,
                    &roll.frames,
                    (&state_names[..], &action_names[..]),
                    period_ns,
                )?;
                let times =
                    if args.duplicate_every > 0 && (uploaded + 1) % args.duplicate_every == 0 {
                        2
                    } else {
                        1
                    };
                let mut receipt = None;
                for _ in 0..times {
                    receipt =
                        Some(uploader.upload(&bytes).with_context(|| {
                            format!("robot {id}: uploading {}", path.display())
                        })?);
                }
                let receipt = receipt.context("no upload")?;
                let rec = RecordedEpisode {
                    id: receipt.id.clone(),
                    robot: id.to_string(),
                    task: task.clone(),
                    instruction,
                    seed,
                    state: roll.frames.iter().map(|f| f.state.clone()).collect(),
                    action: roll.frames.iter().map(|f| f.action.clone()).collect(),
                };
                let json = dir.join(format!("t{t}-e{e}.json"));
                std::fs::write(&json, serde_json::to_vec(&rec)?)
                    .with_context(|| format!("writing {}", json.display()))?;
                println!(
                    "{id}: {task} episode {e} (seed {seed}, {} frames) uploaded as {}{} after {} attempt(s)",
                    roll.frames.len(),
                    &receipt.id[..12.min(receipt.id.len())],
                    if receipt.duplicate {
                        " (duplicate)"
                    } else {
                        ""
                    },
                    receipt.attempts
                );
                uploaded += 1;
                done = true;
                break;
            }
            if !done {
                bail!("robot {id}: the expert never solved {task} (episode {e}) in 20 attempts");
            }
        }
        barrier.wait();
    }
    sim.shutdown()?;
    Ok(uploaded)
}

/// Runs `stellar fleet-sim`.
pub fn run(args: &FleetSimArgs) -> anyhow::Result<()> {
    let mut robots = Vec::new();
    for r in &args.robot {
        let Some((id, token)) = r.split_once('=') else {
            bail!("--robot {r:?}: expected id=token");
        };
        if !stellar_ingest::tokens::valid_robot_id(id) || token.is_empty() {
            bail!(
                "--robot {r:?}: a robot id is 1 to 64 of A-Z a-z 0-9 . _ -, and the token must not be empty"
            );
        }
        robots.push((id.to_string(), token.to_string()));
    }
    if args.episodes_per_task == 0 {
        bail!("--episodes-per-task must be at least 1");
    }
    let args = Arc::new(args.clone());
    let barrier = Arc::new(Barrier::new(robots.len()));
    let handles: Vec<_> = robots
        .into_iter()
        .enumerate()
        .map(|(i, (id, token))| {
            let (args, barrier) = (Arc::clone(&args), Arc::clone(&barrier));
            std::thread::spawn(move || {
                let out = robot(&args, i, &id, &token, &barrier);
                if let Err(e) = &out {
                    // The others would wait at the barrier for this robot's share forever.
                    eprintln!("error: {e:#}");
                    std::process::exit(1);
                }
                out
            })
        })
        .collect();
    let mut total = 0;
    for h in handles {
        total += h
            .join()
            .map_err(|_| anyhow::anyhow!("a robot client panicked"))??;
    }
    println!("fleet-sim: {total} episodes uploaded");
    Ok(())
}
