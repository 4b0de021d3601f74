#![allow(clippy::unwrap_used)]
//! The pipeline's Rerun log: trainer records in, a recording the real `rerun` CLI reads out.

use std::path::{Path, PathBuf};
use std::time::Duration;

use stellar::rerun_log::{RunLog, rerun_arg, run_target};
use stellar_data::Task;
use stellar_knowledge::{KnowledgeSnapshot, ModelKind, ObsKind};
use stellar_policy::LossDict;
use stellar_rerun::SinkTarget;
use stellar_rerun::cli::RerunCli;
use stellar_trainer::{Inspection, KnowledgeUpdate, StepLog};

#[test]
fn the_rerun_argument_defaults_to_the_report_folder_and_can_be_turned_off() {
    let out = Path::new("runs/x");
    assert_eq!(
        rerun_arg(None, out).unwrap(),
        Some(SinkTarget::File(PathBuf::from("runs/x/stellar.rrd")))
    );
    assert_eq!(rerun_arg(Some("none"), out).unwrap(), None);
    assert_eq!(
        rerun_arg(Some("rerun+http://127.0.0.1:9876/proxy"), out).unwrap(),
        Some(SinkTarget::Grpc("rerun+http://127.0.0.1:9876/proxy".into()))
    );
    let err = rerun_arg(Some("runs/x/log.txt"), out).unwrap_err();
    assert!(err.to_string().contains("runs/x/log.txt"), "{err}");
}

#[test]
fn several_runs_get_one_file_each_and_share_a_live_viewer() {
    let base = SinkTarget::File(PathBuf::from("runs/x/stellar.rrd"));
    assert_eq!(run_target(&base, "er", 1, false), base);
    assert_eq!(
        run_target(&base, "t_stellar", 2, true),
        SinkTarget::File(PathBuf::from("runs/x/stellar_t_stellar_seed2.rrd"))
    );
    let live = SinkTarget::Grpc("rerun+http://127.0.0.1:9876/proxy".into());
    assert_eq!(run_target(&live, "er", 0, true), live);
}

fn snapshot(d: usize) -> KnowledgeSnapshot {
    KnowledgeSnapshot {
        format: stellar_knowledge::snapshot::SNAPSHOT_FORMAT,
        version: 1,
        model: ModelKind::Dpmm,
        obs: ObsKind::Diag,
        k: 1,
        d,
        counts: vec![4.0],
        means: vec![vec![0.0; d]],
        variances: vec![vec![1.0; d]],
        covariances: None,
        weights: vec![0.9],
        elbo: None,
        ids: Vec::new(),
        slots: Vec::new(),
    }
}

#[test]
fn a_run_log_records_steps_knowledge_inspections_and_evaluations() {
    let dir = tempfile::tempdir().unwrap();
    let rerun = RerunCli::from_venv(dir.path().join("config")).unwrap();
    let file = dir.path().join("stellar.rrd");
    // Dataset task indices differ from the learning order: the log maps them to stages.
    let tasks = vec![
        Task {
            index: 5,
            instruction: "Hammer the nail.".into(),
            name: Some("hammer-v3".into()),
        },
        Task {
            index: 2,
            instruction: "push".into(),
            name: None,
        },
    ];
    let mut log = RunLog::open(&SinkTarget::File(file.clone()), "test", &tasks, 10).unwrap();
    let d = 10;
    for (stage, task) in tasks.iter().enumerate() {
        for step in 0..10 {
            log.step(&StepLog {
                task: task.index,
                step,
                loss: LossDict {
                    total: 1.0,
                    kl: 0.5,
                    ..LossDict::default()
                },
                components: Some(1),
            })
            .unwrap();
        }
        let latents =
            ndarray::Array2::from_shape_fn((4, d), |(i, j)| ((i * d + j) % 7) as f64 * 0.1);
        let memo = stellar_knowledge::MemoVb::new(stellar_knowledge::KnowledgeConfig::default(), d)
            .unwrap();
        log.knowledge(&KnowledgeUpdate {
            task: task.index,
            round: 0,
            step: 5,
            snapshot: snapshot(d),
            skills: None,
            latents: std::sync::Arc::new(latents),
            took: Duration::ZERO,
            state: std::sync::Arc::new((memo.to_state(), None)),
            batches: 0..1,
        })
        .unwrap();
        log.inspection(
            task,
            &Inspection {
                expert_usage: vec![0.75, 0.25],
                predicted: vec![vec![vec![0.0, 1.0]; 3]],
                demonstrated: vec![vec![vec![0.5, 1.0]; 2]],
            },
        )
        .unwrap();
        log.evaluation(&vec![0.5; stage + 1]).unwrap();
    }
    // A row longer than the tasks is refused, naming it.
    let err = log.evaluation(&[0.1, 0.2, 0.3]).unwrap_err();
    assert!(err.to_string().contains("evaluation row"), "{err}");
    log.close().unwrap();
    rerun.verify(&file).unwrap();
    let found = rerun.entities(&file).unwrap();
    for entity in [
        "/train/loss/total",
        "/train/loss/kl",
        "/train/loss/recon_obs",
        "/knowledge/num_components",
        "/knowledge/latents",
        "/knowledge/components",
        "/experts/usage/hammer-v3",
        "/experts/usage/push",
        "/actions/hammer-v3/predicted",
        "/actions/push/demonstrated",
        "/eval/success_matrix",
        "/eval/success/hammer-v3",
        "/eval/success/push",
    ] {
        assert!(
            found.contains_key(entity),
            "{entity} missing from {:?}",
            found.keys().collect::<Vec<_>>()
        );
    }
    // One row per step, per knowledge update, per evaluation (the refused row is not logged).
    assert_eq!(found["/train/loss/total"].rows, 20);
    assert_eq!(found["/knowledge/num_components"].rows, 20);
    assert_eq!(found["/knowledge/latents"].rows, 2);
    assert_eq!(found["/eval/success_matrix"].rows, 2);
    assert_eq!(found["/eval/success/hammer-v3"].rows, 2);
    assert_eq!(found["/eval/success/push"].rows, 1);

    // The blueprint the recording carries: every view of the layout, rooted where the run
    // logs, each with something to show.
    let views = rerun.blueprint_views(&file).unwrap();
    let expected = [
        ("Knowledge space", "3D", "/knowledge"),
        ("Expert usage", "BarChart", "/experts/usage"),
        ("Success matrix R", "Tensor", "/eval/success_matrix"),
        ("Success per task", "TimeSeries", "/eval/success"),
        (
            "Knowledge components K",
            "TimeSeries",
            "/knowledge/num_components",
        ),
        ("Training loss", "TimeSeries", "/train/loss"),
    ];
    assert_eq!(views.len(), expected.len(), "{views:?}");
    for (name, class, origin) in expected {
        let view = views
            .iter()
            .find(|v| v.name == name)
            .unwrap_or_else(|| panic!("no view `{name}` in {views:?}"));
        assert_eq!((view.class.as_str(), view.origin.as_str()), (class, origin));
        assert!(
            found
                .keys()
                .any(|e| e == origin || e.starts_with(&format!("{origin}/"))),
            "view `{name}` at {origin} has no entity"
        );
    }
    assert_eq!(
        stellar_rerun::blueprint::VIEWS.to_vec(),
        expected.map(|(n, _, _)| n).to_vec()
    );
}

#[test]
fn tasks_of_an_open_stream_join_the_recording_as_they_arrive() {
    let dir = tempfile::tempdir().unwrap();
    let rerun = RerunCli::from_venv(dir.path().join("config")).unwrap();
    let file = dir.path().join("stream.rrd");
    let task = |index: usize, name: &str| Task {
        index,
        instruction: format!("{name} it"),
        name: Some(name.into()),
    };
    // The recording opens before any task is known (`run --follow`).
    let mut log = RunLog::open(&SinkTarget::File(file.clone()), "stream", &[], 5).unwrap();
    log.add_task(&task(0, "reach")).unwrap();
    log.evaluation(&[0.5]).unwrap();
    log.add_task(&task(1, "push")).unwrap();
    log.add_task(&task(1, "push")).unwrap(); // once only
    log.evaluation(&[0.25, 1.0]).unwrap();
    // A row longer than the tasks known so far is still refused.
    assert!(log.evaluation(&[0.1, 0.2, 0.3]).is_err());
    log.close().unwrap();
    rerun.verify(&file).unwrap();
    let found = rerun.entities(&file).unwrap();
    for entity in [
        "/eval/success_matrix",
        "/eval/success/reach",
        "/eval/success/push",
    ] {
        assert!(
            found.contains_key(entity),
            "{entity} missing: {:?}",
            found.keys().collect::<Vec<_>>()
        );
    }
}
