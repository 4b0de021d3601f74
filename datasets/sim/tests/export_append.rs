//! `export_demos` with `append`: exporting one task and appending a second gives, frame by
//! frame, the dataset one export of both tasks gives (the real Meta-World simulator through
//! the project's venv), and appends that would not are refused.

mod common;

use std::path::Path;

use anyhow::Result;
use stellar_data::Episode;
use stellar_lerobot::LeRobotDataset;
use stellar_sim::{EXPORT_REPORT_PATH, ExportConfig, export_demos};

const TASKS: [&str; 2] = ["push-v3", "window-close-v3"];

fn config(out: &Path, tasks: &[&str], append: bool) -> Result<ExportConfig> {
    let mut cfg = ExportConfig::cw10(out, 2);
    cfg.tasks = tasks.iter().map(|s| s.to_string()).collect();
    cfg.sim = common::metaworld(false)?;
    cfg.seed = 7;
    cfg.append = append;
    Ok(cfg)
}

fn episodes(root: &Path) -> Result<Vec<Episode>> {
    Ok(LeRobotDataset::open(root)?
        .stream()
        .collect::<stellar_data::Result<_>>()?)
}

fn json(path: &Path) -> Result<serde_json::Value> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

#[test]
fn appending_a_task_equals_exporting_both_at_once() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let (one_shot, appended) = (dir.path().join("one-shot"), dir.path().join("appended"));
    export_demos(&config(&one_shot, &TASKS, false)?, &mut |_| {})?;
    export_demos(&config(&appended, &TASKS[..1], false)?, &mut |_| {})?;
    let before = episodes(&appended)?;
    assert_eq!(before.len(), 2);

    // Refused without touching the dataset: no --append on a non-empty folder, another seed.
    let e = export_demos(&config(&appended, &TASKS[1..], false)?, &mut |_| {})
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("not empty"), "{e}");
    let mut other_seed = config(&appended, &TASKS[1..], true)?;
    other_seed.seed = 8;
    let e = export_demos(&other_seed, &mut |_| {})
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("stellar_export.json") && e.contains("`seed`"),
        "{e}"
    );
    let mut cameras = config(&appended, &TASKS[1..], true)?;
    cameras.sim = common::metaworld(true)?;
    let e = export_demos(&cameras, &mut |_| {})
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("info.json") && e.contains("features.observation.images"),
        "{e}"
    );
    assert_eq!(episodes(&appended)?, before);

    let report = export_demos(&config(&appended, &TASKS[1..], true)?, &mut |_| {})?;
    let s = &report.summary;
    assert_eq!(
        (s.added_episodes, s.added_tasks, s.episodes, s.tasks),
        (2, 1, 4, 2)
    );

    let (a, b) = (episodes(&appended)?, episodes(&one_shot)?);
    assert_eq!(a.len(), 4);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.index, y.index);
        assert_eq!(x.task, y.task, "episode {}", x.index);
        assert_eq!(
            x.metadata, y.metadata,
            "episode {} (seed, configuration)",
            x.index
        );
        assert_eq!(x.frames, y.frames, "episode {} frames", x.index);
    }
    let task_of = |eps: &[Episode]| -> Vec<String> {
        eps.iter()
            .map(|e| {
                e.metadata["task_name"]
                    .as_str()
                    .unwrap_or_default()
                    .to_string()
            })
            .collect()
    };
    assert_eq!(
        task_of(&a),
        ["push-v3", "push-v3", "window-close-v3", "window-close-v3"]
    );

    // Statistics to float tolerance, and the report lists both exports' tasks in order.
    let (sa, sb) = (
        json(&appended.join("meta/stats.json"))?,
        json(&one_shot.join("meta/stats.json"))?,
    );
    for key in ["observation.state", "action"] {
        for stat in ["min", "max", "mean", "std"] {
            let (p, q) = (&sa[key][stat], &sb[key][stat]);
            let (p, q) = (
                p.as_array().cloned().unwrap_or_default(),
                q.as_array().cloned().unwrap_or_default(),
            );
            assert_eq!(p.len(), q.len());
            for (x, y) in p.iter().zip(&q) {
                let (x, y) = (
                    x.as_f64().unwrap_or(f64::NAN),
                    y.as_f64().unwrap_or(f64::NAN),
                );
                assert!(
                    (x - y).abs() <= 1e-9 * x.abs().max(1.0),
                    "{key}.{stat}: {x} vs {y}"
                );
            }
        }
        assert_eq!(sa[key]["count"], sb[key]["count"]);
    }
    let ra = json(&appended.join(EXPORT_REPORT_PATH))?;
    let names: Vec<&str> = ra["tasks"]
        .as_array()
        .map(|t| t.iter().filter_map(|t| t["task"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(names, TASKS);
    assert_eq!(ra["seed"], 7);
    Ok(())
}
