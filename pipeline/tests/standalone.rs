//! The built binary by itself: with no environment variables but `HOME` and a plain `PATH`,
//! started from a folder of its own, `stellar export` and `stellar run` find the Python
//! environment in Stellar's cache (`~/.cache/stellar/venv`, what `scripts/bootstrap.sh`
//! installs), the simulator server the binary ships and the text encoder, and a short
//! Meta-World run learns and evaluates closed loop; with an empty cache the error names the
//! missing interpreter and the command that installs it.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{TINY_CONFIG, s, text};

/// The binary with nothing of the test's environment but `HOME` and `PATH=/usr/bin:/bin`
/// (`env -i HOME=$HOME PATH=/usr/bin:/bin stellar ...`), run in `dir`.
fn bare(home: &Path, dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stellar"))
        .env_clear()
        .env("HOME", home)
        .env("PATH", "/usr/bin:/bin")
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap()
}

/// `HOME`, when Stellar's cache is the default one below it (the one a bare binary looks in);
/// None when this test run put the cache elsewhere (`STELLAR_CACHE`, `XDG_CACHE_HOME`).
fn home_with_the_cache() -> Option<PathBuf> {
    let home = PathBuf::from(std::env::var_os("HOME")?);
    let default = home.join(".cache/stellar");
    let cache = std::env::var_os("STELLAR_CACHE").map_or_else(|| default.clone(), PathBuf::from);
    (cache == default).then_some(home)
}

#[test]
fn the_binary_exports_and_runs_a_short_metaworld_run_with_only_home_and_path() {
    let Some(home) = home_with_the_cache() else {
        eprintln!("skipped: Stellar's cache is not ~/.cache/stellar in this run");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // Paths relative to the folder it runs in.
    std::fs::write(dir.path().join("tiny.toml"), TINY_CONFIG).unwrap();
    let export = bare(
        &home,
        dir.path(),
        &[
            "export",
            "--tasks",
            "reach-v3",
            "--episodes-per-task",
            "4",
            "--no-images",
            "--out",
            "data",
        ],
    );
    let log = text(&export);
    assert!(export.status.success(), "export:\n{log}");
    let run = bare(
        &home,
        dir.path(),
        &[
            "run",
            "--dataset",
            "data",
            "--config",
            "tiny.toml",
            "--variants",
            "er",
            "--seeds",
            "0",
            "--out",
            "out",
            "--eval",
            "sim",
        ],
    );
    let log = text(&run);
    assert!(run.status.success(), "run:\n{log}");
    assert!(log.contains("evaluation: sim"), "{log}");
    let out = dir.path().join("out");
    let r = stellar_report::read_csv(&out.join("R_er_seed0.csv")).unwrap();
    assert_eq!(r.stages(), 1);
    assert!(
        r.get(0, 0).is_some_and(|v| (0.0..=1.0).contains(&v)),
        "{log}"
    );
    assert!(out.join("stellar.rrd").is_file(), "{log}");
    assert!(
        out.join("checkpoints/er_seed0/task_0/policy.safetensors")
            .is_file()
    );
}

#[test]
fn with_no_python_environment_the_error_names_the_command_that_installs_it() {
    let home = tempfile::tempdir().unwrap();
    let o = bare(
        home.path(),
        home.path(),
        &[
            "export",
            "--tasks",
            "reach-v3",
            "--episodes-per-task",
            "1",
            "--no-images",
            "--out",
            "data",
        ],
    );
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    let python = home.path().join(".cache/stellar/venv/bin/python");
    assert!(
        log.contains(&format!(
            "the Python of the metaworld environment server is missing: {}",
            s(&python)
        )) && log.contains("scripts/bootstrap.sh"),
        "{log}"
    );
}
