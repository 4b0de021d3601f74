//! LeRobot's own loader (`lerobot==0.4.4`, in the environment `scripts/lerobot-env.sh`
//! creates) run on a dataset: what `python/check_lerobot.py` reports of it. Shared by the
//! writer's loader tests and the ingestion service's (which include this file by path), so
//! that both run the same check the same way. Errors say why, in words.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// This crate's folder (`datasets/lerobot`), whichever crate of `datasets/` includes the file.
fn lerobot_crate() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../lerobot")
}

/// The python of the LeRobot environment, created on first use.
pub fn lerobot_python() -> Result<PathBuf, String> {
    let script = lerobot_crate().join("../../scripts/lerobot-env.sh");
    let out = Command::new("bash")
        .arg(&script)
        .output()
        .map_err(|e| format!("running {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} failed (LeRobot's loader is needed for this test):\n{}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let py = PathBuf::from(stdout.lines().last().unwrap_or_default().trim());
    if !py.is_file() {
        return Err(format!(
            "{} printed no python path: {stdout:?}",
            script.display()
        ));
    }
    Ok(py)
}

/// What LeRobot's loader reports for the dataset at `root` (`python/check_lerobot.py`).
pub fn lerobot_view(py: &Path, root: &Path) -> Result<Value, String> {
    let script = lerobot_crate().join("python/check_lerobot.py");
    let out = Command::new(py)
        .arg(&script)
        .arg(root)
        .output()
        .map_err(|e| format!("running {}: {e}", script.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!(
            "LeRobot's loader failed on {}:\n{stdout}\n{}",
            root.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .map_err(|e| format!("check_lerobot.py output: {e}: {stdout}"))
}
