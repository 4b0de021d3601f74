//! The knowledge space grows with the task stream: T-Stellar on two CW10 tasks (state only,
//! real Meta-World demonstrations) separates the tasks' latents, and memoVB, fed only by the
//! trainer's latents, adds components for the second task instead of collapsing to one.
#![allow(clippy::unwrap_used)]

use stellar::config::{PolicyVariant, StellarConfig, Variant};
use stellar::run::{Experiment, run_experiment};
use stellar_sim::{CW10, ExportConfig, export_demos};

#[test]
fn components_are_born_as_tasks_arrive() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cw2-state");
    let mut export = ExportConfig::cw10(&data, 10);
    export.tasks = CW10[..2].iter().map(|s| s.to_string()).collect();
    export.sim.cameras.clear();
    export_demos(&export, &mut |_| {}).unwrap();

    // cw10-cpu's network and learning rate, a shorter schedule.
    let cfg = StellarConfig::from_toml(
        r#"
        preset = "cw10-cpu"
        [train]
        steps_per_task = 400
        batch_size = 32
        n_dp = 50
        n_max = 400
        k_know = 256
        [eval]
        episodes_per_task = 1
        max_steps = 10
        "#,
        "growth.toml",
    )
    .unwrap();
    let exp = Experiment {
        dataset: data,
        tasks: Vec::new(),
        variants: vec![Variant::Continual(PolicyVariant::TStellar)],
        seeds: vec![0],
        workers: 1,
        cluster: stellar::cluster::Cluster::single(),
        out: dir.path().join("run"),
        rerun: None,
        follow: None,
        config_origin: "test".into(),
        stop: Default::default(),
    };
    let results = run_experiment(&cfg, &exp).unwrap();
    let records = &results[0].records;
    assert_eq!(records.len(), 2);
    let k_of = |task: usize| records[task].log.knowledge.last().unwrap().snapshot.k;
    let (k1, k2) = (k_of(0), k_of(1));
    assert!(
        k2 > k1,
        "the second task's latents must get components of their own: K = {k1} after task 1, {k2} after task 2"
    );
    // Every update after the first of a task saw that task's fresh latents only.
    for rec in records {
        for u in &rec.log.knowledge {
            assert!(u.latents.iter().all(|v| v.is_finite()));
        }
    }
}
