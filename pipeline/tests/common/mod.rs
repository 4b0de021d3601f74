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
/// environment `scripts/hdf5-env.sh` sets up.
pub fn write_hdf5_fixtures(dir: &Path, args: &[&str]) {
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
