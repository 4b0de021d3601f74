//! The Meta-World environment server end to end: reproducible resets, chunks, success,
//! error replies, clean shutdown and crash detection.

mod common;

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::json;
use stellar_data::{Environment, ResetRequest};
use stellar_sim::{Error, SimClient};

#[test]
fn same_seed_gives_the_same_first_observation() -> Result<()> {
    let mut env = SimClient::spawn(&common::metaworld(true)?)?;
    assert_eq!(env.spec().state_dim, 39);
    assert_eq!(env.spec().action_dim, 4);
    assert_eq!(env.spec().fps, 80.0);
    let push = env
        .spec()
        .tasks
        .iter()
        .find(|t| t.name.as_deref() == Some("push-v3"))
        .context("push-v3")?;
    assert_eq!(push.instruction, "Push the puck to a goal.");
    let a = env.reset(&ResetRequest::seeded("push-v3", 11))?;
    let b = env.reset(&ResetRequest::seeded("push-v3", 11))?;
    let c = env.reset(&ResetRequest::seeded("push-v3", 12))?;
    assert_eq!(a.observation, b.observation);
    assert_eq!(a.config, b.config);
    assert_ne!(a.observation.state, c.observation.state);
    let img = &a.observation.images["corner2"];
    assert_eq!(img.shape(), [64, 64, 3]);
    assert_eq!(a.observation.images["behindGripper"].shape(), [64, 64, 3]);
    // Resetting to the recorded configuration reproduces the episode start exactly.
    let d = env.reset(&ResetRequest::with_config("push-v3", a.config.clone()))?;
    assert_eq!(d.observation, a.observation);
    env.close()?;
    Ok(())
}

#[test]
fn expert_reaches_success_and_replay_reproduces_states() -> Result<()> {
    let mut env = SimClient::spawn(&common::metaworld(false)?)?;
    let start = env.reset(&ResetRequest::seeded("push-v3", 3))?;
    let roll = env.expert_rollout(500)?;
    assert!(roll.success, "push-v3 expert failed");
    assert_eq!(roll.frames[0].state, start.observation.state);
    // Replaying the recorded actions from the recorded configuration, one chunk at a time.
    env.reset(&ResetRequest::with_config("push-v3", start.config.clone()))?;
    let actions: Vec<Vec<f32>> = roll.frames.iter().map(|f| f.action.clone()).collect();
    let mut last = None;
    for (i, chunk) in actions.chunks(8).enumerate() {
        let out = env.step_chunk(chunk)?;
        let next = (i * 8 + out.executed).min(actions.len());
        if next < actions.len() {
            assert_eq!(
                out.observation.state, roll.frames[next].state,
                "state after {next} actions"
            );
        }
        last = Some(out);
    }
    let last = last.context("no steps")?;
    assert!(last.success);
    assert_eq!(last.episode_step, actions.len());
    assert_eq!(last.observation.state, roll.final_observation.state);
    env.close()?;
    Ok(())
}

#[test]
fn bad_requests_get_error_replies_and_the_server_survives() -> Result<()> {
    let mut env = SimClient::spawn(&common::metaworld(false)?)?;
    let unknown = env.request("no-such-op", json!({}));
    assert!(
        matches!(&unknown, Err(Error::Server { kind, .. }) if kind == "unknown_op"),
        "{unknown:?}"
    );
    let task = env.reset(&ResetRequest::seeded("no-such-task-v3", 0));
    assert!(format!("{:?}", task.err()).contains("unknown Meta-World task"));
    let before = env.request("step", json!({"actions": [[0.0, 0.0, 0.0, 0.0]]}));
    assert!(
        matches!(&before, Err(Error::Server { kind, .. }) if kind == "no_episode"),
        "{before:?}"
    );
    env.reset(&ResetRequest::seeded("reach-v3", 0))?;
    let short = env.request("step", json!({"actions": [[0.0, 1.0]]}));
    assert!(
        matches!(&short, Err(Error::Server { kind, .. }) if kind == "bad_request"),
        "{short:?}"
    );
    let nan = env.request("step", json!({"actions": [[0.0, "x", 0.0, 0.0]]}));
    assert!(nan.is_err());
    let bad_cfg = env.reset(&ResetRequest::with_config(
        "reach-v3",
        json!({"rand_vec": [1.0]}),
    ));
    assert!(bad_cfg.is_err());
    // Still alive and answering.
    let out = env.step(&[0.1, 0.0, 0.0, 0.0])?;
    assert_eq!(out.episode_step, 1);
    assert_eq!(out.observation.state.len(), 39);
    let status = env.shutdown()?;
    assert!(status.success(), "{status}");
    Ok(())
}

#[test]
fn a_killed_server_is_a_clear_error_not_a_hang() -> Result<()> {
    let mut env = SimClient::spawn(&common::metaworld(false)?)?;
    env.reset(&ResetRequest::seeded("reach-v3", 0))?;
    let pid = env.pid();
    let killed = std::process::Command::new("kill")
        .arg("-9")
        .arg(pid.to_string())
        .status()?;
    assert!(killed.success());
    let t = Instant::now();
    let err = env
        .step(&[0.0; 4])
        .err()
        .context("step on a dead server succeeded")?;
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "took {:?}",
        t.elapsed()
    );
    let msg = err.to_string();
    assert!(msg.contains("exited") || msg.contains("sending"), "{msg}");
    // Later calls fail at once.
    assert!(env.step(&[0.0; 4]).is_err());
    Ok(())
}

#[test]
fn a_missed_deadline_is_a_timeout_and_stops_the_server() -> Result<()> {
    let mut env = SimClient::spawn(&common::metaworld(false)?)?;
    env.reset(&ResetRequest::seeded("stick-pull-v3", 0))?;
    env.set_request_timeout(Duration::from_millis(1));
    let t = Instant::now();
    let err = env
        .expert_rollout(500)
        .err()
        .context("a 500-step rollout answered within 1 ms")?;
    assert!(matches!(err, Error::Timeout { .. }), "{err}");
    assert!(t.elapsed() < Duration::from_secs(5));
    assert!(matches!(
        env.step(&[0.0; 4]),
        Err(stellar_data::Error::Environment(_))
    ));
    Ok(())
}
