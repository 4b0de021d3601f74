//! Demonstration export: drive the server's scripted expert task after task, keep the
//! successful, reproducible episodes, and write one LeRobot v3.0 dataset with the Rust writer.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;
use serde_json::json;
use stellar_data::{Environment, Episode, ResetRequest};
use stellar_lerobot::{CameraSpec, LeRobotWriter, WriteSummary, WriterConfig};

use crate::client::{SimClient, SimConfig};
use crate::error::{Error, Result};

/// Continual World's CW10 task sequence (awarelab/continual_world), Meta-World v3 names.
pub const CW10: [&str; 10] = [
    "hammer-v3",
    "push-wall-v3",
    "faucet-close-v3",
    "push-back-v3",
    "stick-pull-v3",
    "handle-press-side-v3",
    "push-v3",
    "shelf-place-v3",
    "window-close-v3",
    "peg-unplug-side-v3",
];

/// The validation sequence of Meta-World v3 tasks, disjoint from CW10: what presets and
/// methods are tuned on, so that CW10 gives final numbers only.
pub const VAL10: [&str; 10] = [
    "reach-v3",
    "door-open-v3",
    "drawer-close-v3",
    "button-press-v3",
    "window-open-v3",
    "faucet-open-v3",
    "handle-pull-v3",
    "coffee-button-v3",
    "pick-place-v3",
    "peg-insert-side-v3",
];

/// Names of Meta-World's 39-d observation (hand, gripper, two objects' pose, the previous
/// frame's 18 values, goal).
pub fn metaworld_state_names() -> Vec<String> {
    let frame = |p: &str| -> Vec<String> {
        let mut v: Vec<String> = ["hand_x", "hand_y", "hand_z", "gripper"]
            .iter()
            .map(|s| format!("{p}{s}"))
            .collect();
        for o in ["obj0", "obj1"] {
            for c in ["x", "y", "z", "qw", "qx", "qy", "qz"] {
                v.push(format!("{p}{o}_{c}"));
            }
        }
        v
    };
    let mut names = frame("");
    names.extend(frame("prev_"));
    names.extend(["goal_x", "goal_y", "goal_z"].iter().map(|s| s.to_string()));
    names
}

/// Names of Meta-World's 4-d action.
pub fn metaworld_action_names() -> Vec<String> {
    ["dx", "dy", "dz", "gripper"]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportConfig {
    /// Tasks in order (Meta-World names).
    pub tasks: Vec<String>,
    /// Successful demonstrations to record per task.
    pub episodes_per_task: usize,
    /// Base seed; episode configurations are drawn from `seed + 1_000_000 * task_position +
    /// attempt`, where `task_position` counts the dataset's exported tasks before this one
    /// (with [`append`](Self::append), the tasks of the earlier exports come first), so
    /// exporting tasks in several appends records the episodes one export of the whole list
    /// would.
    pub seed: u64,
    /// Give up on a task after `attempts_factor * episodes_per_task` expert attempts.
    pub attempts_factor: usize,
    /// Step limit of one expert rollout.
    pub max_steps: usize,
    /// Server and rendering settings (empty `cameras` for state only).
    pub sim: SimConfig,
    /// Output dataset folder (must not exist or be empty, unless `append`).
    pub out: PathBuf,
    /// Add the tasks to the dataset at `out`, made by an earlier export with the same seed,
    /// cameras and image size, instead of creating it. A task already in the dataset gets
    /// more episodes (from the seeds of its new position).
    pub append: bool,
}

impl ExportConfig {
    /// CW10, Meta-World with two 64x64 cameras, 3x attempts, 500 steps.
    pub fn cw10(out: impl Into<PathBuf>, episodes_per_task: usize) -> Self {
        Self {
            tasks: CW10.iter().map(|s| s.to_string()).collect(),
            episodes_per_task,
            seed: 0,
            attempts_factor: 3,
            max_steps: 500,
            sim: SimConfig::metaworld(),
            out: out.into(),
            append: false,
        }
    }
}

/// Whether an export keeps each task's Meta-World name in the dataset's task table (the
/// LeRobot writer's `stellar/name` column), so a run reads `hammer-v3` back as the task's name.
/// Held back: a run on such a dataset labels R's columns and the replay buffer's records by
/// the name, which changes the golden values of the e2e setting (`tests/golden/e2e`, made by
/// `scripts/golden.sh`); turn it on when they are made again. Meanwhile a dataset exported
/// without names resolves Meta-World's names through `metaworld_tasks.json` by instruction
/// (`stellar run --tasks hammer-v3` works either way).
const KEEP_TASK_NAMES: bool = false;

/// Per-task outcome of an export.
#[derive(Clone, Debug, Serialize)]
pub struct TaskExport {
    /// Task name.
    pub task: String,
    /// Language instruction written to the dataset.
    pub instruction: String,
    /// Episodes written.
    pub episodes: usize,
    /// Expert rollouts run.
    pub attempts: usize,
    /// Rollouts that reached success.
    pub successes: usize,
    /// Frames written.
    pub frames: usize,
    /// Wall time for the task, seconds.
    pub seconds: f64,
    /// Steps of each written (successful) episode, in order: what an evaluation horizon must
    /// cover.
    pub lengths: Vec<usize>,
}

impl TaskExport {
    /// Expert success rate over the attempts.
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.attempts.max(1) as f64
    }

    /// The `q`-quantile (0..=1, nearest rank) of the written episodes' lengths; 0 when none.
    pub fn length_quantile(&self, q: f64) -> usize {
        let mut sorted = self.lengths.clone();
        sorted.sort_unstable();
        if sorted.is_empty() {
            return 0;
        }
        let rank = (q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize;
        sorted[rank.clamp(1, sorted.len()) - 1]
    }
}

/// Outcome of an export.
#[derive(Clone, Debug)]
pub struct ExportReport {
    /// Per task, in order.
    pub tasks: Vec<TaskExport>,
    /// What the writer wrote (dataset totals and what this export added).
    pub summary: WriteSummary,
    /// Total wall time, seconds.
    pub seconds: f64,
}

/// Progress notifications of [`export_demos`].
#[derive(Clone, Debug)]
pub enum ExportEvent<'a> {
    /// An expert rollout finished.
    Attempt {
        /// Task name.
        task: &'a str,
        /// Successful episodes so far for this task.
        recorded: usize,
        /// Whether this rollout succeeded.
        success: bool,
    },
    /// A task is complete.
    TaskDone(&'a TaskExport),
}

/// Name of the per-task report written next to the dataset's metadata (every export's
/// tasks in order, the seed, cameras and image size).
pub const EXPORT_REPORT_PATH: &str = "meta/stellar_export.json";

/// The earlier exports' task reports of the dataset at `out`, checked against `cfg`'s seed.
fn earlier_exports(cfg: &ExportConfig) -> Result<Vec<serde_json::Value>> {
    let path = cfg.out.join(EXPORT_REPORT_PATH);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Error::Export(format!(
            "appending needs the report of the export that made the dataset: {}: {e}",
            path.display()
        ))
    })?;
    let report: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::Export(format!("{}: invalid JSON: {e}", path.display())))?;
    let seed = report.get("seed").and_then(serde_json::Value::as_u64);
    if seed != Some(cfg.seed) {
        let seed = seed.map_or("none".to_string(), |s| s.to_string());
        return Err(Error::Export(format!(
            "{}: field `seed`: the dataset was exported with seed {seed}, this export has {}; \
             appended episodes would not be those of one export of all the tasks",
            path.display(),
            cfg.seed
        )));
    }
    report
        .get("tasks")
        .and_then(serde_json::Value::as_array)
        .cloned()
        .ok_or_else(|| Error::Export(format!("{}: field `tasks`: missing list", path.display())))
}

/// The export report of the earlier exports' tasks and `reports`.
fn report_json(
    cfg: &ExportConfig,
    earlier: &[serde_json::Value],
    reports: &[TaskExport],
) -> Result<Vec<u8>> {
    let ser = |e: serde_json::Error| Error::Export(format!("serialising the report: {e}"));
    let mut tasks = earlier.to_vec();
    for r in reports {
        tasks.push(serde_json::to_value(r).map_err(ser)?);
    }
    let v = json!({"tasks": tasks, "seed": cfg.seed, "cameras": cfg.sim.cameras, "image_size": cfg.sim.image_size});
    Ok(serde_json::to_string_pretty(&v).map_err(ser)?.into_bytes())
}

/// Runs the export; `on_event` is called after every rollout and task (for progress bars).
/// Every finished task is committed to the dataset (with the report listing the tasks so
/// far), so readers see whole tasks and a killed export keeps the tasks it finished.
pub fn export_demos(
    cfg: &ExportConfig,
    on_event: &mut dyn FnMut(ExportEvent<'_>),
) -> Result<ExportReport> {
    if cfg.tasks.is_empty() || cfg.episodes_per_task == 0 {
        return Err(Error::Export(
            "need at least one task and one episode per task".into(),
        ));
    }
    let t0 = Instant::now();
    // Checked before the simulator starts: a refused append costs nothing.
    let earlier = if cfg.append {
        earlier_exports(cfg)?
    } else {
        Vec::new()
    };
    let mut env = SimClient::spawn(&cfg.sim)?;
    let spec = env.spec().clone();
    for t in &cfg.tasks {
        if !spec
            .tasks
            .iter()
            .any(|k| k.name.as_deref() == Some(t.as_str()))
        {
            return Err(Error::Export(format!(
                "unknown task {t:?} for backend {}",
                spec.backend
            )));
        }
    }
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
    let cameras = cfg
        .sim
        .cameras
        .iter()
        .map(|c| CameraSpec {
            name: c.clone(),
            height: cfg.sim.image_size[0],
            width: cfg.sim.image_size[1],
        })
        .collect();
    let mut wcfg = WriterConfig::new(spec.fps.round() as u32, state_names, action_names, cameras);
    wcfg.robot_type = Some("sawyer".into());
    let mut writer = if cfg.append {
        LeRobotWriter::append(&cfg.out, wcfg)?
    } else {
        LeRobotWriter::create(&cfg.out, wcfg)?
    };
    let mut reports = Vec::new();
    for (i, task) in cfg.tasks.iter().enumerate() {
        // Seeds follow the task's position among all the dataset's exported tasks.
        let pos = earlier.len() + i;
        let tt = Instant::now();
        let mut rep = TaskExport {
            task: task.clone(),
            instruction: String::new(),
            episodes: 0,
            attempts: 0,
            successes: 0,
            frames: 0,
            seconds: 0.0,
            lengths: Vec::new(),
        };
        let max_attempts = cfg.episodes_per_task * cfg.attempts_factor.max(1);
        while rep.episodes < cfg.episodes_per_task && rep.attempts < max_attempts {
            let seed = cfg.seed + 1_000_000 * pos as u64 + rep.attempts as u64;
            rep.attempts += 1;
            let start = env.reset(&ResetRequest::seeded(task.clone(), seed))?;
            rep.instruction.clone_from(&start.task.instruction);
            let roll = env.expert_rollout(cfg.max_steps)?;
            on_event(ExportEvent::Attempt {
                task,
                recorded: rep.episodes + usize::from(roll.success),
                success: roll.success,
            });
            if !roll.success {
                continue;
            }
            rep.successes += 1;
            let mut metadata = BTreeMap::new();
            metadata.insert("task_name".into(), json!(task));
            metadata.insert("seed".into(), json!(seed));
            metadata.insert("config".into(), start.config.clone());
            metadata.insert("backend".into(), json!(spec.backend));
            metadata.insert("backend_version".into(), json!(spec.backend_version));
            let mut task = start.task.clone();
            if !KEEP_TASK_NAMES {
                task.name = None;
            }
            let ep = Episode {
                index: 0,
                task,
                frames: roll.frames,
                success: Some(true),
                metadata,
            };
            rep.frames += ep.len();
            rep.lengths.push(ep.len());
            writer.add_episode(&ep)?;
            rep.episodes += 1;
        }
        rep.seconds = tt.elapsed().as_secs_f64();
        on_event(ExportEvent::TaskDone(&rep));
        reports.push(rep);
        // Each finished task is committed with the report so far: a killed export keeps the
        // tasks it finished, and an export with `append` goes on from them.
        let name = EXPORT_REPORT_PATH
            .strip_prefix("meta/")
            .unwrap_or(EXPORT_REPORT_PATH);
        writer.stage_meta_file(name, report_json(cfg, &earlier, &reports)?)?;
        writer.commit()?;
    }
    env.shutdown()?;
    let summary = writer.finish()?;
    Ok(ExportReport {
        tasks: reports,
        summary,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
