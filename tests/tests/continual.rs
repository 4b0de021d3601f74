//! The whole pipeline on a tiny real sequence: Meta-World scripted-expert demos exported as
//! LeRobot v3.0, read back through the dataflow, T-Stellar trained task after task with its
//! knowledge space fed by the trainer's latents, closed-loop evaluation, the report on disk.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::{Duration, Instant};

use stellar::config::{PolicyVariant, StellarConfig, Variant};
use stellar::run::{Experiment, RunResult, run_experiment};
use stellar_report::{ClMetrics, read_csv};
use stellar_rerun::SinkTarget;
use stellar_rerun::cli::{Entities, RerunCli, free_port};
use stellar_sim::{CW10, ExportConfig, export_demos};

/// The instructions of the first two CW10 tasks (Meta-World's), in the exported task table.
const INSTRUCTIONS: [&str; 2] = [
    "Hammer a screw on the wall.",
    "Bypass a wall and push a puck to a goal.",
];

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

fn run(dataset: &Path, out: &Path, workers: usize, rerun: Option<SinkTarget>) -> Vec<RunResult> {
    let exp = Experiment {
        dataset: dataset.to_path_buf(),
        tasks: Vec::new(),
        variants: vec![Variant::Continual(PolicyVariant::TStellar)],
        seeds: vec![0],
        workers,
        cluster: stellar::cluster::Cluster::single(),
        out: out.to_path_buf(),
        rerun,
        follow: None,
        config_origin: "tiny.toml".into(),
        stop: Default::default(),
    };
    run_experiment(&tiny_config(), &exp).unwrap()
}

#[test]
fn two_tasks_through_the_whole_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2");
    export(&data);
    let out1 = dir.path().join("run1");
    let rrd = out1.join("stellar.rrd");
    let results = run(&data, &out1, 1, Some(SinkTarget::File(rrd.clone())));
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
        "metrics.png",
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

    // The recording: verified by the real `rerun` and holding every view of the run.
    let rerun = RerunCli::from_venv(dir.path().join("rerun-config")).unwrap();
    rerun.verify(&rrd).unwrap();
    assert_recorded(&rerun.entities(&rrd).unwrap());

    // Two timely workers: the same samples in the same order, hence the same run; streamed
    // live to a headless receiver on loopback this time.
    let received = dir.path().join("received.rrd");
    let receiver = rerun
        .serve_grpc(free_port().unwrap(), &received, Duration::from_secs(60))
        .unwrap();
    let live = SinkTarget::parse(&receiver.url()).unwrap();
    let two = run(&data, &dir.path().join("run2"), 2, Some(live));
    // The receiver saves what it gets as it gets it: poll until the last entity arrives.
    let until = Instant::now() + Duration::from_secs(60);
    while rerun
        .entities(&received)
        .unwrap()
        .get(&format!(
            "/eval/success/{}",
            INSTRUCTIONS[1].replace(' ', "_")
        ))
        .is_none_or(|e| e.rows != 1)
    {
        assert!(Instant::now() < until, "the live stream did not arrive");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_recorded(&rerun.entities(&received).unwrap());
    drop(receiver);
    assert_eq!(two[0].matrix, r.matrix);
    assert_eq!(
        two[0].records[1].log.final_loss,
        r.records[1].log.final_loss
    );
}

/// Every view of a two-task, 12-steps-per-task T-Stellar run is in the recording. Tasks are
/// named by their instructions (a LeRobot task table has no other name).
fn assert_recorded(found: &Entities) {
    let names = found.keys().collect::<Vec<_>>();
    let rows = |path: &str| {
        found
            .get(path)
            .unwrap_or_else(|| panic!("{path} missing from {names:?}"))
            .rows
    };
    // Every training step, on both tasks.
    assert_eq!(rows("/train/loss/total"), 24);
    assert_eq!(rows("/train/loss/kl"), 24);
    assert_eq!(rows("/knowledge/num_components"), 24);
    // Three knowledge updates per task (steps 0, 5, 10).
    assert_eq!(rows("/knowledge/latents"), 6);
    assert_eq!(rows("/knowledge/components"), 6);
    for task in INSTRUCTIONS {
        let task = task.replace(' ', "_");
        assert_eq!(rows(&format!("/experts/usage/{task}")), 1);
        assert_eq!(rows(&format!("/actions/{task}/predicted")), 1);
        assert_eq!(rows(&format!("/actions/{task}/demonstrated")), 1);
    }
    // One success row per stage; task 1 evaluated twice, task 2 once.
    assert_eq!(rows("/eval/success_matrix"), 2);
    assert_eq!(
        rows(&format!(
            "/eval/success/{}",
            INSTRUCTIONS[0].replace(' ', "_")
        )),
        2
    );
    assert_eq!(
        rows(&format!(
            "/eval/success/{}",
            INSTRUCTIONS[1].replace(' ', "_")
        )),
        1
    );
}
