//! The dataflow reproduces the golden values of the e2e setting (tests/golden/README.md says
//! which commit made them and why they were made again): the same R, bit-identical policy
//! weights and replay buffers at every checkpoint of T-Stellar, TS-Stellar and ER, and the same
//! memoVB state to 1e-12 relative (`scripts/golden.sh` made the values).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

#[test]
fn the_graph_reproduces_the_golden_values_of_the_e2e_setting() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = tempfile::tempdir().unwrap();
    let made = Command::new("bash")
        .arg(root.join("scripts/golden.sh"))
        .arg(env!("CARGO_BIN_EXE_stellar"))
        .arg(out.path())
        .env("GOLDEN_SETTINGS", "e2e")
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "scripts/golden.sh failed:\n{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let compared = Command::new("python3")
        .arg(root.join("scripts/python/golden_compare.py"))
        .arg(root.join("tests/golden"))
        .arg(out.path())
        .arg("e2e")
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&compared.stdout);
    println!("{report}");
    assert!(
        compared.status.success(),
        "differs from the golden values:\n{report}"
    );
    assert_eq!(
        report.lines().filter(|l| l.starts_with("ok")).count(),
        11,
        "{report}"
    );
}
