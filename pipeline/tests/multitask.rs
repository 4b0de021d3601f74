//! The multitask upper bound end to end on real Meta-World demonstrations: `stellar export`,
//! then `stellar run --variants multitask` trains one model on both tasks pooled for
//! `steps_per_task * M` steps, evaluates every task once in the simulator and reports a joint
//! matrix (FWT / NBT n/a, AUC = Final SR) in the CSV, metrics.md and metrics.csv.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use stellar::config::{StellarConfig, Variant};
use stellar::run::{Experiment, run_experiment};
use stellar_report::{ClMetrics, read_csv};

const TINY: &str = r#"
preset = "cpu-small"
[train]
steps_per_task = 6
batch_size = 4
n_dp = 4
n_max = 6
k_know = 32
[eval]
episodes_per_task = 1
max_steps = 10
"#;

const TASKS: [&str; 2] = ["hammer-v3", "push-wall-v3"];

fn stellar(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_stellar"))
        .args(args)
        .output()
        .expect("run stellar");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(
        out.status.success(),
        "stellar {args:?} failed:\n{stdout}\n{stderr}"
    );
    stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn multitask_bound_runs_and_reports_a_joint_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let tasks = TASKS.join(",");
    stellar(&[
        "export",
        "--tasks",
        tasks.as_str(),
        "--episodes-per-task",
        "2",
        "--out",
        s(&data),
    ]);

    // Through the command line, as a user runs it.
    let out = dir.path().join("run");
    let printed = stellar(&[
        "run",
        "--dataset",
        s(&data),
        "--config",
        s(&config),
        "--variants",
        "multitask",
        "--out",
        s(&out),
    ]);
    assert!(printed.contains("| all (joint) |"), "{printed}");
    assert!(
        printed.contains("| Multitask | 1 | n/a | n/a |"),
        "{printed}"
    );

    // R: one joint row evaluating both tasks; the metrics follow from it.
    let r = read_csv(&out.join("R_multitask_seed0.csv")).unwrap();
    assert!(r.is_joint());
    // Columns are the tasks' instructions, in the dataset's order.
    let ds = stellar_lerobot::LeRobotDataset::open(&data).unwrap();
    let instructions: Vec<String> = ds
        .spec()
        .tasks
        .iter()
        .map(|t| t.instruction.clone())
        .collect();
    assert_eq!(r.tasks(), instructions);
    assert_eq!(r.stages(), 1);
    let rates: Vec<f64> = (0..2).map(|j| r.get(0, j).unwrap()).collect();
    assert!(rates.iter().all(|v| (0.0..=1.0).contains(v)), "{rates:?}");
    let m = ClMetrics::from_matrix(&r);
    assert!(m.fwt.is_nan() && m.nbt.is_nan());
    assert_eq!(m.final_sr, (rates[0] + rates[1]) / 2.0);
    assert_eq!(m.auc, m.final_sr);
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(
        md.contains("upper bound") && md.contains("| all (joint) |"),
        "{md}"
    );
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(&row[..6], ["Multitask", "1", "", "", "", ""], "{csv}");
    assert_eq!(row[8].parse::<f64>().unwrap(), m.final_sr);
    assert!(out.join("R_multitask_seed0_heatmap.png").is_file());
    assert!(
        !out.join("R_multitask_seed0_curves.png").exists(),
        "one evaluation per task is no curve"
    );

    // Through the library: one pooled stage of steps_per_task * M steps over both tasks'
    // samples, and the same R (the run is deterministic for its seed).
    let exp = Experiment {
        dataset: data.clone(),
        tasks: Vec::new(),
        variants: vec![Variant::Multitask],
        seeds: vec![0],
        workers: 2,
        cluster: stellar::cluster::Cluster::single(),
        out: dir.path().join("lib"),
        rerun: None,
        follow: None,
        config_origin: "test".into(),
        stop: Default::default(),
    };
    let results =
        run_experiment(&StellarConfig::from_toml(TINY, "tiny.toml").unwrap(), &exp).unwrap();
    let one = &results[0];
    assert_eq!(one.records.len(), 1, "one pooled stage");
    let log = &one.records[0].log;
    assert_eq!(log.steps, 12);
    let steps: Vec<usize> = log.knowledge.iter().map(|u| u.step).collect();
    assert_eq!(
        steps,
        vec![0, 4, 8],
        "knowledge updates over the whole pooled run"
    );
    assert_eq!(
        one.matrix, r,
        "two workers, same samples in the same order, same R"
    );
}
