//! The fixtures: HDF5 files written by h5py (`python/write_fixtures.py`, in the Python
//! environment of `scripts/hdf5-env.sh`) into a temporary folder once per test binary, with
//! `expected.json`, the values the script wrote.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The python with h5py (installs it on first use).
pub fn python() -> PathBuf {
    let out = Command::new("bash")
        .arg(repo().join("scripts/hdf5-env.sh"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "scripts/hdf5-env.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// Runs the fixture writer into `dir` with extra arguments.
pub fn write_fixtures(dir: &Path, args: &[&str]) {
    let out = Command::new(python())
        .arg(repo().join("datasets/hdf5/python/write_fixtures.py"))
        .arg(dir)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "write_fixtures.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The folder of this binary's fixtures (default sizes), written on first use.
pub fn fixtures() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        write_fixtures(dir.path(), &[]);
        dir
    })
    .path()
}

/// `expected.json` of the fixtures.
pub fn expected() -> &'static Value {
    static EXPECTED: OnceLock<Value> = OnceLock::new();
    EXPECTED.get_or_init(|| {
        let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    })
}

/// A JSON matrix as f32 rows (the reader's f64 -> f32 conversion is libhdf5's, which rounds
/// to nearest as `as f32` does).
pub fn rows(v: &Value) -> Vec<Vec<f32>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        })
        .collect()
}
