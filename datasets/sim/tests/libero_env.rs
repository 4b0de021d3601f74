//! `scripts/libero-env.sh` with no fit Python (LIBERO's pins need CPython 3.9-3.11): where the
//! only `python3` is 3.12, as on Ubuntu 24.04, it stops before creating anything and says
//! which Python it needs, why, and how to give it one. Runs without LIBERO installed.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A folder of the tools the script uses besides Python, and a `python3` that says it is 3.12.
fn fake_path(dir: &Path) -> PathBuf {
    let bin = dir.join("bin");
    if bin.is_dir() {
        return bin;
    }
    std::fs::create_dir_all(&bin).unwrap();
    for tool in ["mkdir", "flock", "cat", "dpkg", "rm", "id"] {
        let found = Command::new("bash")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .unwrap();
        let path = String::from_utf8_lossy(&found.stdout).trim().to_string();
        if !path.is_empty() {
            std::os::unix::fs::symlink(path, bin.join(tool)).unwrap();
        }
    }
    // Answers the script's version probe (`-c 'import sys; print(minor)'`) with 12.
    let python = bin.join("python3");
    std::fs::write(&python, "#!/bin/sh\necho 12\n").unwrap();
    std::process::Command::new("chmod")
        .arg("+x")
        .arg(&python)
        .status()
        .unwrap();
    bin
}

fn run(dir: &Path, python: Option<&Path>) -> Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/libero-env.sh");
    let mut c = Command::new("/bin/bash");
    c.arg(script)
        .env("PATH", fake_path(dir))
        .env("STELLAR_CACHE", dir.join("cache"))
        .env_remove("PYTHON");
    if let Some(p) = python {
        c.env("PYTHON", p);
    }
    c.output().unwrap()
}

#[test]
fn a_python_newer_than_3_11_stops_the_script_saying_which_it_needs() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(dir.path(), None);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("needs a Python 3.9-3.11 (python3 is 3.12)")
            && err.contains("mujoco 2.3.7")
            && err.contains("PYTHON=/path/to/python3.11"),
        "{err}"
    );
    assert!(!dir.path().join("cache/libero-venv").exists());

    // A PYTHON given that does not fit is refused too, naming it.
    let python = dir.path().join("bin/python3");
    let o = run(dir.path(), Some(&python));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains(&format!("PYTHON={} is Python 3.12", python.display())),
        "{err}"
    );
}
