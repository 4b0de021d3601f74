#![allow(clippy::unwrap_used)]
//! Live logging: the real `rerun` binary as a headless gRPC receiver on loopback (no viewer,
//! saving what it receives), the sink connected to it.

mod common;

use std::time::{Duration, Instant};

use stellar_rerun::cli::free_port;
use stellar_rerun::{RerunSink, SinkTarget};

fn wait_until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let until = Instant::now() + timeout;
    while !ok() {
        assert!(Instant::now() < until, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_headless_receiver_gets_the_live_stream() {
    let dir = tempfile::tempdir().unwrap();
    let rerun = common::rerun_cli(&dir.path().join("config"));
    let received = dir.path().join("received.rrd");
    let receiver = rerun
        .serve_grpc(free_port().unwrap(), &received, Duration::from_secs(60))
        .unwrap();
    let url = receiver.url();
    assert!(
        SinkTarget::parse(&url)
            .unwrap()
            .reachable(Duration::from_secs(5))
    );
    let target = SinkTarget::parse(&url).unwrap();
    assert_eq!(target, SinkTarget::Grpc(url.clone()));
    let sink = RerunSink::open(&target, "live test").unwrap();
    let expected = common::log_run(&sink);
    sink.close().unwrap();
    // The receiver writes what it gets as it gets it; wait for all of it.
    let mut found = Default::default();
    wait_until(
        "the receiver to save every entity",
        Duration::from_secs(60),
        || {
            found = rerun.entities(&received).unwrap();
            common::all_present(&found, &expected)
        },
    );
    common::assert_logged(&found, &expected);
    drop(receiver);
    // A receiver killed mid-stream leaves no footer; re-encoding its file must verify.
    let merged = dir.path().join("merged.rrd");
    rerun.merge(&received, &merged).unwrap();
    rerun.verify(&merged).unwrap();
    let timelines = rerun.timelines(&merged).unwrap();
    assert!(
        timelines.contains("step") && timelines.contains("task"),
        "{timelines:?}"
    );
}

#[test]
fn closing_without_a_receiver_is_an_error_naming_the_url() {
    let port = free_port().unwrap();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    assert!(
        !SinkTarget::parse(&url)
            .unwrap()
            .reachable(Duration::from_secs(1))
    );
    let sink = RerunSink::open(&SinkTarget::parse(&url).unwrap(), "nobody").unwrap();
    // Messages spread over time as a run logs them (each its own chunk): more than the gRPC
    // client buffers, so that a close waiting for delivery would never return.
    for step in 0..300 {
        let at = stellar_rerun::At { step, task: 0 };
        sink.log_losses(at, &[("total", 1.0), ("sm", 0.5), ("kl", 0.1)])
            .unwrap();
        sink.log_component_count(at, 1).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let (done, closed) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = done.send(sink.close());
    });
    let err = closed
        .recv_timeout(Duration::from_secs(120))
        .expect("close returned")
        .unwrap_err();
    assert!(err.to_string().contains(&url), "{err}");
    // Dropping an unclosed live sink does not hang either.
    let sink = RerunSink::open(&SinkTarget::parse(&url).unwrap(), "dropped").unwrap();
    for step in 0..300 {
        sink.log_component_count(stellar_rerun::At { step, task: 0 }, 1)
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let (done, dropped) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        drop(sink);
        let _ = done.send(());
    });
    dropped
        .recv_timeout(Duration::from_secs(120))
        .expect("drop returned");
}
