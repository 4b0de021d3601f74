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
