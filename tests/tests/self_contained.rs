//! The repository is self-contained: no file in it names a path outside the clone (a folder
//! beside the checkout, the machine it was written on), so a user's clone builds, runs and
//! passes its tests with nothing beside it.
//!
//! Checked on every file git tracks or would track (`git ls-files --cached --others
//! --exclude-standard`), text files only:
//! - no literal `../shared` or `/work/` (the project's side folders and its machines' paths);
//! - no run of `../` that climbs above the clone, resolved against the file's own folder (how
//!   `include_str!`, `#[path]`, Markdown links and scripts' `dirname` paths resolve) and, for
//!   Rust code other than `include_*!` and `#[path]`, against its crate's folder (how `CARGO_MANIFEST_DIR` joins
//!   resolve).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

/// Literal strings that always point outside the clone.
const FORBIDDEN: &[&str] = &["../shared", "/work/"];

fn repo_root() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("..")
}

/// The files of the repository, relative to its root.
fn repo_files(root: &Path) -> Result<Vec<PathBuf>> {
    let out = Command::new("git")
        .args([
            "ls-files",
            "-z",
            "--cached",
            "--others",
            "--exclude-standard",
        ])
        .current_dir(root)
        .output()
        .context("running git ls-files (the check lists the repository's files with git)")?;
    if !out.status.success() {
        bail!(
            "git ls-files in {} failed: {}",
            root.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(out
        .stdout
        .split(|&b| b == 0)
        .filter(|name| !name.is_empty())
        .map(|name| PathBuf::from(String::from_utf8_lossy(name).into_owned()))
        .collect())
}

/// Number of folders between the repository root and `dir` (both relative to the root).
fn depth(dir: &Path) -> usize {
    dir.components().count()
}

/// The folder of the crate that holds `file` (the nearest ancestor with a Cargo.toml), or the
/// root.
fn crate_dir(root: &Path, file: &Path) -> PathBuf {
    let mut dir = file.parent();
    while let Some(d) = dir {
        if d.as_os_str().is_empty() {
            break;
        }
        if root.join(d).join("Cargo.toml").is_file() {
            return d.to_path_buf();
        }
        dir = d.parent();
    }
    PathBuf::new()
}

/// Each run of `../` in `line` that starts a path (not inside a longer name), as its count of
/// `../` and its byte offset.
fn parent_runs(line: &str) -> Vec<(usize, usize)> {
    let bytes = line.as_bytes();
    let mut runs = Vec::new();
    let mut i = 0;
    while i + 3 <= bytes.len() {
        let starts_path =
            i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || b"_./".contains(&bytes[i - 1]));
        if starts_path && &bytes[i..i + 3] == b"../" {
            let start = i;
            let mut count = 0;
            while i + 3 <= bytes.len() && &bytes[i..i + 3] == b"../" {
                count += 1;
                i += 3;
            }
            runs.push((count, start));
        } else {
            i += 1;
        }
    }
    runs
}

/// Every place in `text` (the contents of `file`) that names a path outside the clone.
fn escapes(root: &Path, file: &Path, text: &str) -> Vec<String> {
    let mut found = Vec::new();
    let own_dir = file.parent().unwrap_or(Path::new(""));
    let is_rust = file.extension().is_some_and(|e| e == "rs");
    let crate_depth = depth(&crate_dir(root, file));
    for (n, line) in text.lines().enumerate() {
        for literal in FORBIDDEN {
            if line.contains(literal) {
                found.push(format!("{}:{}: `{literal}`", file.display(), n + 1));
            }
        }
        for (count, at) in parent_runs(line) {
            // `include_*!` and `#[path]` name files relative to the file itself.
            let from_crate = is_rust && !line.contains("include_") && !line.contains("#[path");
            let limit = if from_crate {
                crate_depth
            } else {
                depth(own_dir)
            };
            if count > limit {
                let shown: String = line[at..].chars().take(60).collect();
                found.push(format!(
                    "{}:{}: `{shown}` climbs {count} folders from {} (depth {limit})",
                    file.display(),
                    n + 1,
                    if from_crate {
                        "its crate"
                    } else {
                        "its folder"
                    }
                ));
            }
        }
    }
    found
}

#[test]
fn no_file_in_the_repository_names_a_path_outside_it() -> Result<()> {
    let root = repo_root();
    let files = repo_files(&root)?;
    assert!(
        files.len() > 100,
        "git listed only {} files under {}",
        files.len(),
        root.display()
    );
    let me = Path::new("tests/tests/self_contained.rs");
    let mut found = Vec::new();
    for file in files.iter().filter(|f| f.as_path() != me) {
        let Ok(bytes) = std::fs::read(root.join(file)) else {
            continue; // listed but deleted in the work tree
        };
        if let Ok(text) = std::str::from_utf8(&bytes) {
            found.extend(escapes(&root, file, text));
        }
    }
    assert!(
        found.is_empty(),
        "paths outside the clone:\n{}",
        found.join("\n")
    );
    Ok(())
}

#[test]
fn the_check_finds_what_it_looks_for() {
    let root = repo_root();
    let rust = Path::new("datasets/lerobot/tests/reader_sample.rs");
    // The line that used to read the LeRobot sample from beside the checkout.
    let old = r#"                .join("../../../shared/data/lerobot_v3_sample")"#;
    assert_eq!(escapes(&root, rust, old).len(), 2, "literal and climb");
    assert_eq!(
        escapes(&root, rust, r#".join("../../../other/x")"#).len(),
        1,
        "three folders up from a crate two deep"
    );
    assert!(escapes(&root, rust, r#".join("../core/x")"#).is_empty());
    let include = r#"include_str!("../../../pipeline/presets/paper.toml")"#;
    assert!(escapes(&root, rust, include).is_empty(), "file-relative");
    let module = r#"#[path = "../../../sinks/robot/tests/common/mod.rs"]"#;
    assert!(escapes(&root, rust, module).is_empty(), "file-relative too");
    let outside = r#"#[path = "../../../../elsewhere/mod.rs"]"#;
    assert_eq!(escapes(&root, rust, outside).len(), 1, "past the root");
    let doc = Path::new("docs/RESULTS.md");
    assert!(escapes(&root, doc, "[readme](../README.md)").is_empty());
    assert_eq!(escapes(&root, doc, "see ../../elsewhere").len(), 1);
    assert!(escapes(&root, doc, "name../x and a/../b").is_empty());
    assert_eq!(escapes(&root, doc, "/work/main/x").len(), 1);
}
