//! The dataflow reproduces the golden values of the e2e setting (tests/golden/README.md says
//! which commit made them and why they were made again): the same R, bit-identical policy
//! weights and replay buffers at every checkpoint of T-Stellar, TS-Stellar and ER, and the same
//! memoVB state to 1e-12 relative (`scripts/golden.sh` made the values).
//!
//! `scripts/golden.sh` pins every library whose kernels follow the CPU to one code path
//! (`scripts/portable-numerics.sh`), so the values hold on any x86-64 CPU. The second test is
//! the check that would have caught a CPU-dependent comparison on the developer's machine: it
//! reruns the setting with each of those libraries asked for an instruction level below this
//! machine's (AVX2 where it has AVX-512, none of AVX-512, AVX2 or FMA for glibc's libm); with
//! the pins in force nothing changes, and a library whose pin goes missing computes other bits
//! and fails it here.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `scripts/golden.sh` for the e2e setting with `env`, compares the result with the
/// committed values (only `variants`' files when given) and returns the number of checks that
/// agreed; panics with the comparison's report on any difference.
fn make_and_compare(env: &[(&str, &str)], variants: Option<&str>) -> usize {
    let root = root();
    let out = tempfile::tempdir().unwrap();
    let made = Command::new("bash")
        .arg(root.join("scripts/golden.sh"))
        .arg(env!("CARGO_BIN_EXE_stellar"))
        .arg(out.path())
        .env("GOLDEN_SETTINGS", "e2e")
        .envs(env.iter().copied())
        .env(
            "GOLDEN_VARIANTS",
            variants.unwrap_or("t_stellar,ts_stellar,er"),
        )
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "scripts/golden.sh failed:\n{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let mut compare = Command::new("python3");
    compare
        .arg(root.join("scripts/python/golden_compare.py"))
        .arg(root.join("tests/golden"))
        .arg(out.path())
        .arg("e2e");
    if let Some(v) = variants {
        compare.args(["--variants", v]);
    }
    let compared = compare.output().unwrap();
    let report = String::from_utf8_lossy(&compared.stdout);
    println!("{report}");
    assert!(
        compared.status.success(),
        "differs from the golden values:\n{report}"
    );
    report.lines().filter(|l| l.starts_with("ok")).count()
}

#[test]
fn the_graph_reproduces_the_golden_values_of_the_e2e_setting() {
    assert_eq!(make_and_compare(&[], None), 11);
}

/// What each library picks from on its own, held one level below a current AVX-512 machine.
const LOWER_THAN_THE_MACHINE: &[(&str, &str)] = &[
    ("ATEN_CPU_CAPABILITY", "avx2"),
    ("MKL_CBWR", "AVX2"),
    ("ONEDNN_MAX_CPU_ISA", "AVX2"),
    ("GALLIUM_OVERRIDE_CPU_CAPS", "sse2"),
    ("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR"),
    (
        "GLIBC_TUNABLES",
        "glibc.cpu.hwcaps=-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD",
    ),
];

#[test]
fn the_golden_values_hold_with_the_instruction_level_forced_lower() {
    let checked = make_and_compare(LOWER_THAN_THE_MACHINE, Some("t_stellar"));
    // R, the two checkpoints' tensors and the final memoVB state.
    assert_eq!(checked, 4);
}
