//! `stellar deploy`: a trained policy closed loop on a robot, through the robot sink's safety
//! layer and watchdog, every command recorded (MCAP) and logged to Rerun.
//!
//! - `--robot g1`: the AgiBot G1 (or `--embodiment FILE`) behind a UDP bridge of ROS 2
//!   messages (`--connect`; `stellar sim-g1` is a kinematic one), on the system clock, one
//!   episode of `--max-steps` policy actions for the `--task` instruction.
//! - `--robot metaworld`: the Meta-World server through the same loop, on simulated time: the
//!   checkpoint's tasks on the evaluation seeds of `stellar run` (`eval.episodes_per_task`
//!   rollouts of at most `eval.max_steps` steps each), the success rates printed beside the
//!   run's own evaluation of the checkpoint (its last row of R), which they equal.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use stellar_data::Task;
use stellar_eval::EVAL_SEED_OFFSET;
use stellar_lerobot::LeRobotDataset;
use stellar_rerun::RerunSink;
use stellar_robot::{
    Deployment, Embodiment, EpisodeOutcome, McapLog, SafetyConfig, SteppedClock, SystemClock,
    UdpRobot,
};
use stellar_sim::{SimClient, SimConfig};

use crate::deploy_view::DeployView;
use crate::deployed::{DeployedCheckpoint, PolicyChunks};
use crate::metaworld_robot::{MetaWorldRobot, metaworld_embodiment, metaworld_safety};

/// The deploy log's file name in `--out`.
pub const DEPLOY_LOG: &str = "deploy.mcap";
/// The summary's file name in `--out`.
pub const SUMMARY: &str = "summary.json";
/// Policy actions of a G1 episode unless `--max-steps` says otherwise (10 s at 30 Hz).
const G1_STEPS: usize = 300;

/// Which robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotKind {
    /// The AgiBot G1 dual-arm robot behind a UDP bridge.
    G1,
    /// The Meta-World server (simulated time).
    Metaworld,
}

/// Arguments of `stellar deploy`.
#[derive(Debug, clap::Args)]
pub struct DeployArgs {
    /// The task checkpoint: `<out>/checkpoints/<variant>_seed<seed>/task_<m>`, or the
    /// `<variant>_seed<seed>` folder (its latest).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The robot.
    #[arg(long, value_enum)]
    pub robot: RobotKind,
    /// Output folder: the deploy log (`deploy.mcap`), `summary.json` and the Rerun recording.
    #[arg(long)]
    pub out: PathBuf,
    /// The run's configuration (default: `config.toml` of the run the checkpoint is in).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The task: for the G1 its instruction (one); for Meta-World names of tasks the
    /// checkpoint learned (default: all of them).
    #[arg(long = "task")]
    pub tasks: Vec<String>,
    /// Meta-World: episodes per task (default: the run's `eval.episodes_per_task`).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Policy actions per episode (default: Meta-World the run's `eval.max_steps`, G1 300).
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Safety configuration (TOML: `velocity_ramp_s`, `hold_after_ms`, `stop_after_ms`);
    /// default: `stellar_robot::SafetyConfig`'s defaults (from the G1's limits).
    #[arg(long)]
    pub safety: Option<PathBuf>,
    /// G1: the embodiment (TOML; default the built-in G1).
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// G1: the robot bridge, `host:port` (UDP).
    #[arg(long, default_value = "127.0.0.1:7879")]
    pub connect: String,
    /// Rerun recording: a file, `rerun+http://HOST:PORT/proxy`, or `none` (default
    /// `<out>/deploy.rrd`).
    #[arg(long, value_name = "PATH_OR_URL")]
    pub rerun: Option<String>,
}

/// One task's result.
#[derive(Debug, Clone, Serialize)]
pub struct TaskSummary {
    /// The task (name, else instruction).
    pub task: String,
    /// Episodes run.
    pub episodes: usize,
    /// Each episode's success, in seed order (Meta-World; empty for the G1, which has no
    /// success signal).
    pub successes: Vec<bool>,
    /// Success rate over them (Meta-World).
    pub success_rate: Option<f64>,
    /// The run's evaluation of the checkpoint on this task (its last row of R), when known.
    pub run_success_rate: Option<f64>,
    /// Policy actions sent.
    pub steps: usize,
    /// Hold commands sent.
    pub holds: usize,
    /// Commands refused.
    pub refused: usize,
    /// Joint-steps clamped, velocity-limited and acceleration-limited.
    pub limited: [usize; 3],
    /// Why episodes stopped early.
    pub stopped: Vec<String>,
}

/// What `summary.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct DeploySummary {
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// `g1` or `metaworld`.
    pub robot: String,
    /// The deploy log.
    pub log: PathBuf,
    /// Per task.
    pub tasks: Vec<TaskSummary>,
}

/// Runs `stellar deploy`.
pub fn run(args: &DeployArgs) -> anyhow::Result<()> {
    let safety = match &args.safety {
        Some(path) => SafetyConfig::load(path)?,
        None => SafetyConfig::default(),
    };
    let mut checkpoint = DeployedCheckpoint::load(&args.checkpoint, args.config.as_deref())?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow::anyhow!("{}: creating the output folder: {e}", args.out.display()))?;
    let log_path = args.out.join(DEPLOY_LOG);
    let target = crate::rerun_log::rerun_arg(args.rerun.as_deref(), &args.out)?.map(|t| match t {
        stellar_rerun::SinkTarget::File(p) if p == args.out.join("stellar.rrd") => {
            stellar_rerun::SinkTarget::File(args.out.join("deploy.rrd"))
        }
        other => other,
    });
    let sink = match &target {
        Some(t) => match RerunSink::open(t, "stellar deploy") {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("rerun: {e}; deploying without the view");
                None
            }
        },
        None => None,
    };
    let tasks = match args.robot {
        RobotKind::Metaworld => deploy_metaworld(args, &mut checkpoint, &safety, &log_path, sink)?,
        RobotKind::G1 => vec![deploy_g1(args, &mut checkpoint, &safety, &log_path, sink)?],
    };
    let summary = DeploySummary {
        checkpoint: checkpoint.dir.clone(),
        robot: match args.robot {
            RobotKind::G1 => "g1".into(),
            RobotKind::Metaworld => "metaworld".into(),
        },
        log: log_path,
        tasks,
    };
    print_summary(&summary);
    let path = args.out.join(SUMMARY);
    let text = serde_json::to_string_pretty(&summary)?;
    crate::lock::write_atomic(&path, |tmp| {
        std::fs::write(tmp, text.as_bytes())
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", tmp.display()))
    })?;
    println!("deploy log: {}", summary.log.display());
    Ok(())
}

fn print_summary(s: &DeploySummary) {
    println!(
        "| task | episodes | success (deploy) | success (run's R) | holds | refused | stopped |"
    );
    println!("|---|---|---|---|---|---|---|");
    for t in &s.tasks {
        let percent = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{:.1}", 100.0 * r));
        println!(
            "| {} | {} | {} | {} | {} | {} | {} |",
            t.task,
            t.episodes,
            percent(t.success_rate),
            percent(t.run_success_rate),
            t.holds,
            t.refused,
            t.stopped.len()
        );
    }
}

fn summarise(
    task: String,
    outcomes: &[EpisodeOutcome],
    simulated: bool,
    run: Option<f64>,
) -> TaskSummary {
    let wins = outcomes.iter().filter(|o| o.success).count();
    let mut limited = [0; 3];
    for o in outcomes {
        for (a, b) in limited.iter_mut().zip(o.limited) {
            *a += b;
        }
    }
    TaskSummary {
        task,
        episodes: outcomes.len(),
        successes: if simulated {
            outcomes.iter().map(|o| o.success).collect()
        } else {
            Vec::new()
        },
        success_rate: simulated.then(|| wins as f64 / outcomes.len().max(1) as f64),
        run_success_rate: run,
        steps: outcomes.iter().map(|o| o.steps).sum(),
        holds: outcomes.iter().map(|o| o.holds).sum(),
        refused: outcomes.iter().map(|o| o.refused).sum(),
        limited,
        stopped: outcomes.iter().filter_map(|o| o.stopped.clone()).collect(),
    }
}

/// The tasks the checkpoint learned, in order, as its dataset has them (or, when the dataset
/// is gone, as Meta-World names them).
fn learned_tasks(checkpoint: &DeployedCheckpoint, env: &SimClient) -> anyhow::Result<Vec<Task>> {
    let run = &checkpoint.manifest.run;
    let names = &run.tasks[..checkpoint.manifest.tasks_done.min(run.tasks.len())];
    let dataset = Path::new(&run.dataset);
    let all = match LeRobotDataset::open(dataset) {
        Ok(ds) => ds.spec().tasks.clone(),
        Err(_) => stellar_data::Environment::spec(env).tasks.clone(),
    };
    crate::run::select_tasks(&all, names, dataset)
}

fn deploy_metaworld(
    args: &DeployArgs,
    checkpoint: &mut DeployedCheckpoint,
    safety: &SafetyConfig,
    log_path: &Path,
    sink: Option<RerunSink>,
) -> anyhow::Result<Vec<TaskSummary>> {
    let env = SimClient::spawn(&SimConfig::metaworld().state_only())?;
    let spec = stellar_data::Environment::spec(&env).clone();
    if spec.action_dim != checkpoint.action_dim() || spec.state_dim != checkpoint.state_dim() {
        anyhow::bail!(
            "{}: the policy acts in {} dimensions and reads a {}-d state; Meta-World's are {} \
             and {}: refused",
            checkpoint.dir.display(),
            checkpoint.action_dim(),
            checkpoint.state_dim(),
            spec.action_dim,
            spec.state_dim
        );
    }
    let learned = learned_tasks(checkpoint, &env)?;
    let chosen: Vec<(usize, Task)> = if args.tasks.is_empty() {
        learned.into_iter().enumerate().collect()
    } else {
        let picked = crate::run::select_tasks(&learned, &args.tasks, &checkpoint.dir)?;
        picked
            .into_iter()
            .map(|t| {
                let j = learned.iter().position(|l| *l == t).unwrap_or(0);
                (j, t)
            })
            .collect()
    };
    let episodes = args
        .episodes
        .unwrap_or(checkpoint.config.eval.episodes_per_task);
    let max_steps = args.max_steps.unwrap_or(checkpoint.config.eval.max_steps);
    let row: Vec<f64> = checkpoint
        .last_row()
        .map(<[f64]>::to_vec)
        .unwrap_or_default();
    let robot = MetaWorldRobot::new(env);
    let state_names = stellar_robot::Robot::state_names(&robot);
    let mut view = DeployView::new(sink, state_names);
    let mut deployment = Deployment::new(
        metaworld_embodiment(),
        metaworld_safety(safety),
        robot,
        Some(McapLog::create(log_path)?),
        SteppedClock::new(),
    )?;
    deployment.write_metadata(
        "deploy",
        BTreeMap::from([
            ("robot".to_string(), "metaworld".to_string()),
            (
                "checkpoint".to_string(),
                checkpoint.dir.display().to_string(),
            ),
        ]),
    )?;
    let mut summaries = Vec::new();
    for (j, task) in chosen {
        deployment.robot_mut().set_task(&task)?;
        let name = crate::rerun_log::task_name(&task);
        let mut policy = PolicyChunks::new(checkpoint, task)?;
        let mut outcomes = Vec::with_capacity(episodes);
        for i in 0..episodes {
            let seed = EVAL_SEED_OFFSET + i as u64;
            outcomes.push(deployment.run_episode(&mut policy, seed, max_steps, &mut view)?);
            if deployment.sink().is_estopped() {
                // Latched: later episodes would send nothing. Reset for the next rollout, as
                // an operator would after a simulated fault (the log has the event).
                deployment.reset_estop(None)?;
            }
        }
        drop(policy);
        summaries.push(summarise(name, &outcomes, true, row.get(j).copied()));
    }
    let (robot, _) = deployment.finish()?;
    robot.close()?;
    view.close();
    Ok(summaries)
}

fn deploy_g1(
    args: &DeployArgs,
    checkpoint: &mut DeployedCheckpoint,
    safety: &SafetyConfig,
    log_path: &Path,
    sink: Option<RerunSink>,
) -> anyhow::Result<TaskSummary> {
    let embodiment = match &args.embodiment {
        Some(path) => Embodiment::load(path)?,
        None => Embodiment::agibot_g1(),
    };
    let width = embodiment.action_layout.len();
    if checkpoint.action_dim() != width || checkpoint.state_dim() != width {
        anyhow::bail!(
            "{}: the policy acts in {} dimensions and reads a {}-d state; the embodiment `{}` \
             commands and reports {width} joints (its action layout): refused",
            checkpoint.dir.display(),
            checkpoint.action_dim(),
            checkpoint.state_dim(),
            embodiment.name
        );
    }
    let instruction = match args.tasks.as_slice() {
        [one] => one.clone(),
        other => anyhow::bail!(
            "--robot g1 takes one --task (the instruction), got {}",
            other.len()
        ),
    };
    let task = Task {
        index: 0,
        instruction: instruction.clone(),
        name: None,
    };
    let robot = UdpRobot::connect(&args.connect, &embodiment)?;
    let state_names = stellar_robot::Robot::state_names(&robot);
    let mut view = DeployView::new(sink, state_names);
    let mut deployment = Deployment::new(
        embodiment,
        safety.clone(),
        robot,
        Some(McapLog::create(log_path)?),
        SystemClock::start(),
    )?;
    deployment.write_metadata(
        "task",
        BTreeMap::from([("instruction".to_string(), instruction.clone())]),
    )?;
    let max_steps = args.max_steps.unwrap_or(G1_STEPS);
    let mut policy = PolicyChunks::new(checkpoint, task)?;
    // A refusal to start (no first state to anchor the safety layer at) is an error naming
    // the robot; a bad state later ends the episode, and the summary says why.
    let outcome = deployment
        .run_episode(&mut policy, 0, max_steps, &mut view)
        .map_err(|e| anyhow::anyhow!("the G1 at {}: {e}", args.connect))?;
    drop(policy);
    deployment.finish()?;
    view.close();
    Ok(summarise(instruction, &[outcome], false, None))
}
