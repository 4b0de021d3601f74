//! The whole pipeline on a tiny real sequence: Meta-World scripted-expert demos exported as
//! LeRobot v3.0, read back through the dataflow, T-Stellar trained task after task with its
//! knowledge space fed by the trainer's latents, closed-loop evaluation, the report on disk.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use stellar::config::{StellarConfig, Variant};
use stellar::run::{Experiment, RunResult, run_experiment};
use stellar_report::{ClMetrics, read_csv};
use stellar_sim::{CW10, ExportConfig, export_demos};

fn export(dir: &Path) {
    let mut cfg = ExportConfig::cw10(dir, 2);
    cfg.tasks = CW10[..2].iter().map(|s| s.to_string()).collect();
    export_demos(&cfg, &mut |_| {}).unwrap();
}

fn tiny_config() -> StellarConfig {
    StellarConfig::from_toml(
        r#"
        preset = "cpu-small"
        [train]
        steps_per_task = 12
        batch_size = 8
        n_dp = 5
        n_max = 12
        k_know = 64
        [eval]
        episodes_per_task = 1
        max_steps = 20
        "#,
        "tiny.toml",
    )
    .unwrap()
}

fn run(dataset: &Path, out: &Path, workers: usize) -> Vec<RunResult> {
    let exp = Experiment {
        dataset: dataset.to_path_buf(),
        tasks: Vec::new(),
        variants: vec![Variant::TStellar],
        seeds: vec![0],
        workers,
        out: out.to_path_buf(),
    };
    run_experiment(&tiny_config(), &exp).unwrap()
}

#[test]
fn two_tasks_through_the_whole_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    export(&data);
    let out1 = dir.path().join("run1");
    let results = run(&data, &out1, 1);
    assert_eq!(results.len(), 1);
    let r = &results[0];

    // R: one row per learned task, lower triangle filled, rates in [0, 1].
    assert_eq!(r.matrix.stages(), 2);
    assert_eq!(r.matrix.tasks().len(), 2);
    for i in 0..2 {
        for j in 0..=i {
            let v = r.matrix.get(i, j).unwrap();
            assert!((0.0..=1.0).contains(&v), "R[{i}][{j}] = {v}");
        }
    }
    assert_eq!(
        r.matrix.get(0, 1),
        None,
        "task 2 is not evaluated before it is learned"
    );

    // The report on disk says the same as the run.
    let csv = out1.join("R_t_stellar_seed0.csv");
    let from_disk = read_csv(&csv).unwrap();
    assert_eq!(ClMetrics::from_matrix(&from_disk), r.metrics);
    for file in [
        "metrics.md",
        "metrics.csv",
        "R_t_stellar_seed0_heatmap.png",
        "R_t_stellar_seed0_curves.png",
    ] {
        assert!(out1.join(file).is_file(), "{file} missing");
    }
    let md = std::fs::read_to_string(out1.join("metrics.md")).unwrap();
    assert!(md.contains("T-Stellar"), "{md}");

    // The knowledge space is fed by the trainer's latents: updates at steps 0, 5, 10 of every
    // task, each on the latents of the knowledge buffer (at most k_know of them), and it keeps
    // its components across the task boundary.
    assert_eq!(r.records.len(), 2);
    for rec in &r.records {
        let steps: Vec<usize> = rec.log.knowledge.iter().map(|u| u.step).collect();
        assert_eq!(steps, vec![0, 5, 10]);
        for u in &rec.log.knowledge {
            let n = u.latents.len() / 10;
            assert!((8..=64).contains(&n), "{n} latents");
            assert!(u.latents.iter().all(|v| v.is_finite()));
            assert_eq!(u.snapshot.d, 10);
            assert!(u.snapshot.k >= 1);
        }
    }
    let first = &r.records[0].log.knowledge;
    let second = &r.records[1].log.knowledge;
    // The first update of task 2 warm-starts from the state after task 1.
    assert!(second[0].snapshot.version > first.last().unwrap().snapshot.version);
    let n_first: f64 = first.last().unwrap().snapshot.counts.iter().sum();
    let n_second: f64 = second.last().unwrap().snapshot.counts.iter().sum();
    assert!(
        n_second > n_first,
        "task 2's latents are added to task 1's: {n_first} -> {n_second}"
    );
    assert!(r.records[1].log.replay_len > r.records[0].log.replay_len);

    // Two timely workers: the same samples in the same order, hence the same run.
    let two = run(&data, &dir.path().join("run2"), 2);
    assert_eq!(two[0].matrix, r.matrix);
    assert_eq!(
        two[0].records[1].log.final_loss,
        r.records[1].log.final_loss
    );
}
