//! Evaluation by choice (`--eval sim|offline|none|auto`) on real Meta-World demonstrations:
//! offline evaluation scores each seen task by action error on its held-out episodes, which
//! never reach training; `none` learns without evaluating; `auto` picks the simulator when it
//! knows every task; a task too small to hold episodes out is refused, naming it.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use stellar::feed::{DatasetTasks, TaskFeed, held_out_episodes};
use stellar_lerobot::LeRobotDataset;
use stellar_report::{Measure, read_csv};

mod common;
use common::{
    TINY_CONFIG as CONFIG, export_metaworld, offline_matrix, run_er as run, text, tiny_config,
};

/// Two Meta-World tasks' demonstrations, `episodes` each, state only.
fn export(data: &Path, episodes: usize) {
    export_metaworld(data, &["drawer-close-v3", "reach-v3"], episodes);
}

#[test]
fn offline_evaluation_scores_held_out_episodes_that_training_never_sees() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    export(&data, 4);
    let config = tiny_config(dir.path());

    // The split the dataflow feeds: with holdout 0.25 of 4 episodes, the last one of each task
    // is held out; the learned ones are the other three, on every worker shard together.
    let ds = LeRobotDataset::open(&data).unwrap();
    let tasks = ds.spec().tasks.clone();
    let feed = DatasetTasks {
        dataset: data.clone(),
        tasks: tasks.clone(),
        holdout: Some(0.25),
    };
    for task in &tasks {
        let all: Vec<usize> = ds
            .episodes()
            .iter()
            .enumerate()
            .filter(|(_, m)| m.tasks.contains(&task.instruction))
            .map(|(p, _)| p)
            .collect();
        assert_eq!(all.len(), 4);
        let mut learned: Vec<usize> = (0..2)
            .flat_map(|w| feed.episodes(task, w, 2))
            .map(|e| e.unwrap().index)
            .collect();
        learned.sort();
        let held: Vec<usize> = held_out_episodes(&data, task, None, 0.25)
            .unwrap()
            .iter()
            .map(|e| e.index)
            .collect();
        assert_eq!(held, vec![all[3]], "{}", task.instruction);
        assert_eq!(learned, all[..3].to_vec(), "{}", task.instruction);
    }

    // The run: R holds action errors, every learned cell present and finite.
    let out = dir.path().join("offline");
    let o = run(&data, &config, &out, "offline");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("evaluation: offline"), "{log}");
    assert!(log.contains("action error on the seen tasks"), "{log}");
    let csv = std::fs::read_to_string(out.join("R_er_seed0.csv")).unwrap();
    assert!(csv.starts_with("# measure: action_error"), "{csv}");
    let r = offline_matrix(&out);
    // Scaled actions are in [-1, 1]: an untrained-scale error would be far above this bound.
    assert!(r.get(1, 1).unwrap() < 4.0, "{csv}");
    let heatmap = out.join("R_er_seed0_heatmap.png");
    assert!(heatmap.is_file());

    // `none`: learned, checkpointed, nothing evaluated.
    let none = dir.path().join("none");
    let o = run(&data, &config, &none, "none");
    assert!(o.status.success(), "{}", text(&o));
    let csv = std::fs::read_to_string(none.join("R_er_seed0.csv")).unwrap();
    assert!(csv.starts_with("# measure: none"), "{csv}");
    assert!(
        none.join("checkpoints/er_seed0/task_1/policy.safetensors")
            .is_file()
    );

    // `auto` on Meta-World tasks evaluates in the simulator.
    let auto = dir.path().join("auto");
    let o = run(&data, &config, &auto, "auto");
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("evaluation: sim"), "{log}");
    assert_eq!(
        read_csv(&auto.join("R_er_seed0.csv")).unwrap().measure(),
        Measure::SuccessRate
    );
}

#[test]
fn a_task_too_small_to_hold_out_from_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    export(&data, 1);
    let config = tiny_config(dir.path());
    let out = dir.path().join("out");
    let o = run(&data, &config, &out, "offline");
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    assert!(
        log.contains("task Push and close a drawer.: 1 episode(s)")
            && log.contains("leaves none to learn from"),
        "{log}"
    );
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, CONFIG.replace("holdout = 0.25", "holdout = 1.5")).unwrap();
    let o = run(&data, &bad, &out, "offline");
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    assert!(
        log.contains("eval.holdout") && log.contains("bad.toml"),
        "{log}"
    );
}
