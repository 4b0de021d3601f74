#![allow(clippy::unwrap_used)]
//! A run's recording to an .rrd file, read back by the real `rerun` CLI.

mod common;

use stellar_rerun::{RerunSink, SinkTarget};

#[test]
fn an_rrd_file_holds_every_entity_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let rerun = common::rerun_cli(&dir.path().join("config"));
    // A folder that does not exist yet: the sink creates it.
    let file = dir.path().join("run/stellar.rrd");
    let target = SinkTarget::parse(file.to_str().unwrap()).unwrap();
    let sink = RerunSink::open(&target, "test run").unwrap();
    let expected = common::log_run(&sink);
    sink.close().unwrap();
    rerun.verify(&file).unwrap();
    let found = rerun.entities(&file).unwrap();
    common::assert_logged(&found, &expected);
    let timelines = rerun.timelines(&file).unwrap();
    for t in ["step", "task"] {
        assert!(timelines.contains(t), "timeline {t} missing: {timelines:?}");
    }
}

#[test]
fn a_file_in_an_unwritable_place_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("not_a_dir");
    std::fs::write(&blocker, b"x").unwrap();
    let file = blocker.join("sub/stellar.rrd");
    let target = SinkTarget::File(file.clone());
    let err = RerunSink::open(&target, "x").unwrap_err();
    assert!(
        err.to_string().contains(&file.display().to_string()),
        "{err}"
    );
}

#[test]
fn bad_data_is_refused_with_the_entity_named() {
    let dir = tempfile::tempdir().unwrap();
    let target = SinkTarget::File(dir.path().join("bad.rrd"));
    let sink = RerunSink::open(&target, "bad").unwrap();
    let at = stellar_rerun::At { step: 0, task: 0 };
    let err = sink
        .log_expert_usage(at, "hammer", &[f64::NAN, 1.0])
        .unwrap_err();
    assert!(err.to_string().contains("experts/usage/hammer"), "{err}");
    let ragged = vec![vec![vec![0.0_f32, 1.0], vec![0.0]]];
    let err = sink
        .log_action_chunks(at, "hammer", &ragged, &[])
        .unwrap_err();
    assert!(
        err.to_string().contains("actions/hammer/predicted"),
        "{err}"
    );
    assert!(err.to_string().contains("step 1"), "{err}");
    sink.close().unwrap();
}

#[test]
fn the_expert_map_is_one_point_per_sample_coloured_by_task() {
    let dir = tempfile::tempdir().unwrap();
    let rerun = common::rerun_cli(&dir.path().join("config"));
    let file = dir.path().join("map.rrd");
    let sink = RerunSink::open(&SinkTarget::File(file.clone()), "map").unwrap();
    sink.log_tasks(&["reach".into(), "push".into()]).unwrap();
    let at = stellar_rerun::At { step: 0, task: 1 };
    let points = [[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]];
    sink.log_expert_map(at, &points, &[0, 1, 1]).unwrap();
    // Mismatched or non-finite input is refused, naming what.
    let err = sink.log_expert_map(at, &points, &[0]).unwrap_err();
    assert!(err.to_string().contains("expert map"), "{err}");
    let err = sink
        .log_expert_map(at, &[[f64::NAN, 0.0]], &[0])
        .unwrap_err();
    assert!(err.to_string().contains("expert map"), "{err}");
    sink.close().unwrap();
    rerun.verify(&file).unwrap();
    let found = rerun.entities(&file).unwrap();
    let map = &found["/experts/map"];
    for column in [
        "Points2D:positions",
        "Points2D:colors",
        "Points2D:class_ids",
    ] {
        assert!(
            map.columns.contains(column),
            "{column} missing: {:?}",
            map.columns
        );
    }
    assert!(
        map.columns
            .iter()
            .any(|c| c.starts_with("AnnotationContext")),
        "the task names label the map: {:?}",
        map.columns
    );
}
