//! What the pipeline's process-level tests share: the binary, its output, token hashes and a
//! learner small enough for a test.
// Each test binary uses its own part of this module.
#![allow(dead_code, clippy::unwrap_used)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// A few optimisation steps on the `cpu-small` network, one short rollout, a quarter of each
/// task's episodes held out: a run that only has to go through every stage.
pub const TINY_CONFIG: &str = r#"
preset = "cpu-small"
[train]
steps_per_task = 10
batch_size = 8
n_dp = 5
n_max = 10
k_know = 32
torch_threads = 1
[eval]
episodes_per_task = 1
max_steps = 20
holdout = 0.25
"#;

/// The workspace root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The `stellar` binary, run from the workspace root (where it finds the simulator server).
pub fn stellar() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_stellar"));
    cmd.current_dir(repo());
    cmd
}

/// `stellar` with `args`, run to its end.
pub fn stellar_with(args: &[&str]) -> Output {
    stellar().args(args).output().unwrap()
}

/// Stdout, then stderr.
pub fn text(out: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// `stellar run` of ER, seed 0, on `data` with `config` into `out`, evaluated by `eval`
/// (`sim`, `offline`, `none` or `auto`), without Rerun.
pub fn run_er(data: &Path, config: &Path, out: &Path, eval: &str) -> Output {
    let (data, config, out) = (s(data), s(config), s(out));
    stellar_with(&[
        "run",
        "--dataset",
        &data,
        "--config",
        &config,
        "--variants",
        "er",
        "--seeds",
        "0",
        "--out",
        &out,
        "--rerun",
        "none",
        "--eval",
        eval,
    ])
}

/// Runs `datasets/hdf5/python/write_fixtures.py` into `dir` with `args`, in the h5py
/// environment `scripts/hdf5-env.sh` sets up; returns the values it wrote
/// (`dir/expected.json`).
pub fn write_hdf5_fixtures(dir: &Path, args: &[&str]) -> serde_json::Value {
    let env = Command::new("bash")
        .arg(repo().join("scripts/hdf5-env.sh"))
        .output()
        .unwrap();
    assert!(
        env.status.success(),
        "{}",
        String::from_utf8_lossy(&env.stderr)
    );
    let python = String::from_utf8_lossy(&env.stdout).trim().to_string();
    let out = Command::new(python)
        .arg(repo().join("datasets/hdf5/python/write_fixtures.py"))
        .arg(dir)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap()
}

/// A path as an argument.
pub fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Stdout and stderr of a command that must have succeeded (else both, in the panic).
pub fn ok(out: Output, what: &str) -> String {
    let text = text(&out);
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}

/// SHA-256 of `bytes` in hex, by coreutils' `sha256sum` (an independent implementation of
/// what the service stores for a token and computes for an upload's id).
pub fn sha256sum(bytes: &[u8]) -> String {
    let mut child = Command::new("sha256sum")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(bytes).unwrap();
    String::from_utf8(child.wait_with_output().unwrap().stdout).unwrap()[..64].to_string()
}

/// Writes `dir/<name>`: the `cw10-cpu` preset with 120 steps per task and a small knowledge
/// budget (a T-Stellar that learns 3-4 Meta-World tasks in about a minute each here), then
/// `eval` (an `[eval]` table's lines).
pub fn small_learner(dir: &Path, name: &str, eval: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!(
            "preset = \"cw10-cpu\"\n[train]\nsteps_per_task = 120\nn_dp = 40\nn_max = 120\n\
             k_know = 128\ntorch_threads = 1\n[eval]\n{eval}\n"
        ),
    )
    .unwrap();
    path
}

/// Writes [`TINY_CONFIG`] to `dir/tiny.toml` and returns its path.
pub fn tiny_config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, TINY_CONFIG).unwrap();
    path
}

/// Exports `episodes` scripted-expert demonstrations of each of `tasks` (Meta-World's
/// environment names), state only, as a LeRobot dataset at `data`.
pub fn export_metaworld(data: &Path, tasks: &[&str], episodes: usize) {
    let mut export = stellar_sim::ExportConfig::cw10(data, episodes);
    export.tasks = tasks.iter().map(|t| t.to_string()).collect();
    export.sim.cameras = Vec::new();
    stellar_sim::export_demos(&export, &mut |_| {}).unwrap();
}

/// The matrix R of the ER run in `out` after two tasks, scored offline: action errors, every
/// learned cell finite and positive.
pub fn offline_matrix(out: &Path) -> stellar_report::SuccessMatrix {
    let r = stellar_report::read_csv(&out.join("R_er_seed0.csv")).unwrap();
    assert_eq!(r.measure(), stellar_report::Measure::ActionError);
    assert_eq!(r.stages(), 2);
    for (i, j) in [(0, 0), (1, 0), (1, 1)] {
        let v = r.get(i, j).unwrap();
        assert!(v.is_finite() && v > 0.0, "R[{i}][{j}] = {v}");
    }
    r
}

/// The first task's checkpoint of the ER run in `out` holds a camera encoder (`resnet_*`
/// tensors) and names `camera` in its embedded configuration: the network read images, not
/// the state alone.
pub fn assert_camera_in_checkpoint(out: &Path, camera: &str) {
    let bytes = std::fs::read(out.join("checkpoints/er_seed0/task_0/policy.safetensors")).unwrap();
    let has = |s: &str| bytes.windows(s.len()).any(|w| w == s.as_bytes());
    assert!(
        has("resnet_") && has(&format!("\\\"{camera}\\\"")),
        "no camera {camera} in the checkpoint"
    );
}

/// Every episode of the LeRobot dataset at `root`, in order.
pub fn read_episodes(root: &Path) -> Vec<stellar_data::Episode> {
    stellar_lerobot::LeRobotDataset::open(root)
        .unwrap()
        .stream()
        .collect::<stellar_data::Result<_>>()
        .unwrap()
}
