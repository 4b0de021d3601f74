//! `stellar sim-g1`: the kinematic G1 (`stellar_robot::SimG1`) behind a UDP socket, the robot
//! `stellar deploy --robot g1` drives in tests and demos. It checks every command it receives,
//! the first included, against the embodiment's position, speed and acceleration limits; it
//! can start away from home (`--start-pose`) and fail its state stream (`--stall-after`,
//! `--fault`). It runs until SIGINT / SIGTERM, then writes what it received (`--record`).

use std::net::UdpSocket;
use std::path::PathBuf;

use serde::Serialize;
use stellar_robot::{Embodiment, JointCommand, SimG1, StateFault};

/// Arguments of `stellar sim-g1`.
#[derive(Debug, clap::Args)]
pub struct SimG1Args {
    /// Address to listen on (UDP).
    #[arg(long, default_value = "127.0.0.1:7879")]
    pub bind: String,
    /// The embodiment (TOML; default the built-in G1).
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// Start at rest at this pose instead of home: `NAME=VALUE` pairs separated by commas
    /// (joints not named start at home), e.g. `idx21_arm_l_joint1=0.8,left_gripper=0.5`.
    #[arg(long, value_name = "NAME=VALUE,...")]
    pub start_pose: Option<String>,
    /// Stop publishing the joint state after this many control ticks (a stalled
    /// observation stream); commands are still applied.
    #[arg(long)]
    pub stall_after: Option<u64>,
    /// Fail the state stream after `--fault-after` control ticks: `stall` (no state),
    /// `freeze` (the last state again, same stamp), `nan` (a NaN position), `garbled` (a
    /// datagram that does not decode); commands are still applied.
    #[arg(long, requires = "fault_after", conflicts_with = "stall_after")]
    pub fault: Option<StateFault>,
    /// When `--fault` begins, in control ticks.
    #[arg(long, requires = "fault")]
    pub fault_after: Option<u64>,
    /// On exit, write every command received, every limit a command broke and the final
    /// joint positions here (JSON).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// What `--record` holds.
#[derive(Debug, Serialize)]
struct SimRecord<'a> {
    ticks: u64,
    commands: Vec<CommandRecord<'a>>,
    violations: &'a [String],
    positions: &'a [f64],
}

#[derive(Debug, Serialize)]
struct CommandRecord<'a> {
    topic: &'a str,
    stamp_ns: u64,
    names: &'a [String],
    positions: &'a [f64],
}

impl<'a> From<&'a JointCommand> for CommandRecord<'a> {
    fn from(c: &'a JointCommand) -> Self {
        Self {
            topic: &c.topic,
            stamp_ns: c.stamp_ns,
            names: &c.names,
            positions: &c.positions,
        }
    }
}

/// Runs `stellar sim-g1`.
pub fn run(args: &SimG1Args) -> anyhow::Result<()> {
    let embodiment = match &args.embodiment {
        Some(path) => Embodiment::load(path)?,
        None => Embodiment::agibot_g1(),
    };
    let mut sim = SimG1::new(embodiment)?;
    if let Some(pose) = &args.start_pose {
        sim = sim.start_at(&SimG1::parse_pose(pose)?)?;
    }
    if let Some(n) = args.stall_after {
        sim = sim.stall_after(n);
    }
    if let (Some(fault), Some(n)) = (args.fault, args.fault_after) {
        sim = sim.fault_after(n, fault);
    }
    let socket = UdpSocket::bind(&args.bind)
        .map_err(|e| anyhow::anyhow!("{}: binding the UDP socket: {e}", args.bind))?;
    let stop = crate::commands::run::stop_on_signals()?;
    println!("sim-g1: listening on {}", socket.local_addr()?);
    let sim = sim.serve_udp(socket, &stop)?;
    println!(
        "sim-g1: {} ticks, {} commands, {} violations",
        sim.ticks(),
        sim.received().len(),
        sim.violations().len()
    );
    if let Some(path) = &args.record {
        let record = SimRecord {
            ticks: sim.ticks(),
            commands: sim.received().iter().map(CommandRecord::from).collect(),
            violations: sim.violations(),
            positions: sim.positions(),
        };
        let text = serde_json::to_string(&record)?;
        crate::lock::write_atomic(path, |tmp| {
            std::fs::write(tmp, text.as_bytes())
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", tmp.display()))
        })?;
    }
    Ok(())
}
