#![allow(clippy::unwrap_used)]
//! The deployment loop on the kinematic G1 over the robot link, on a stepped clock: a stream
//! of out-of-limit and NaN actions reaches the robot clamped or refused, and is logged; a
//! stalled observation stream holds, then stops, at the deadlines; the same loop over UDP to
//! the simulator on its own thread. The deploy log is read back with the workspace's MCAP
//! reader.

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use stellar_mcap::{InstructionSource, RecordingLayout, read_recording};
use stellar_robot::{
    ChunkSource, Deployment, EVENT_TOPIC, Embodiment, LocalSimG1, McapLog, RobotObservation,
    SafetyConfig, SimG1, SteppedClock, SystemClock, UdpRobot, wire,
};

/// A scripted policy: `chunks` in turn, then the last one again.
struct Scripted {
    chunks: Vec<Vec<Vec<f32>>>,
    next: usize,
    seen: Vec<RobotObservation>,
}

impl Scripted {
    fn new(chunks: Vec<Vec<Vec<f32>>>) -> Self {
        Self {
            chunks,
            next: 0,
            seen: Vec::new(),
        }
    }
}

impl ChunkSource for Scripted {
    fn reset(&mut self, _seed: u64) -> Result<(), String> {
        Ok(())
    }

    fn next_chunk(&mut self, observation: &RobotObservation) -> Result<Vec<Vec<f32>>, String> {
        self.seen.push(observation.clone());
        let c = self.chunks[self.next.min(self.chunks.len() - 1)].clone();
        self.next += 1;
        Ok(c)
    }
}

fn layout(g1: &Embodiment) -> RecordingLayout {
    RecordingLayout {
        state_topics: vec![wire::STATE_TOPIC.to_string()],
        action_topics: g1.command_topics(),
        instruction: InstructionSource::Metadata {
            name: "task".into(),
            key: "instruction".into(),
        },
        rate_hz: g1.control_rate_hz,
        cameras: Vec::new(),
    }
}

/// The deploy log's events, decoded from their `std_msgs/String` JSON.
fn events(path: &Path) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == EVENT_TOPIC)
        .map(|m| {
            let text = stellar_ros2::decode_string(&m.data).unwrap();
            serde_json::from_str(&text).unwrap()
        })
        .collect()
}

fn task_metadata() -> BTreeMap<String, String> {
    BTreeMap::from([("instruction".to_string(), "Wave.".to_string())])
}

/// The robot's received commands grouped by tick (stamp), in embodiment joint order.
fn by_tick(sim: &SimG1, g1: &Embodiment) -> Vec<(u64, Vec<f64>)> {
    let order: Vec<String> = g1.joints().map(|j| j.name.clone()).collect();
    let mut ticks: BTreeMap<u64, BTreeMap<String, f64>> = BTreeMap::new();
    for c in sim.received() {
        let t = ticks.entry(c.stamp_ns).or_default();
        for (n, p) in c.names.iter().zip(&c.positions) {
            t.insert(n.clone(), *p);
        }
    }
    ticks
        .into_iter()
        .map(|(s, m)| (s, order.iter().map(|n| m[n]).collect()))
        .collect()
}

#[test]
fn out_of_limit_and_nan_actions_reach_the_g1_clamped_or_refused_and_logged() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = Embodiment::agibot_g1();
    let safety = SafetyConfig::default();
    let robot = LocalSimG1::new(SimG1::new(g1.clone()).unwrap());
    let log = McapLog::create(&path).unwrap();
    let mut d = Deployment::new(
        g1.clone(),
        safety.clone(),
        robot,
        Some(log),
        SteppedClock::new(),
    )
    .unwrap();
    d.write_metadata("task", task_metadata()).unwrap();
    // Two chunks far outside every limit (+5 and -5 on every joint), then one whose third row
    // has a NaN on the right gripper (action dimension 15).
    let far = |v: f32| vec![vec![v; 16]; 8];
    let mut bad = far(0.0);
    bad[2][15] = f32::NAN;
    let mut policy = Scripted::new(vec![far(5.0), far(-5.0), bad]);
    let out = d.run_episode(&mut policy, 7, 1000, &mut ()).unwrap();
    // 8 + 8 + 2 rows went out; the NaN row was refused and latched the e-stop.
    assert_eq!(out.steps, 18, "{out:?}");
    assert_eq!(out.refused, 1);
    let stopped = out.stopped.clone().unwrap();
    assert!(
        stopped.contains("e-stop") && stopped.contains("right_gripper"),
        "{stopped}"
    );
    assert!(d.sink().is_estopped());
    assert!(
        out.limited[0] > 0 && out.limited[1] > 0 && out.limited[2] > 0,
        "{out:?}"
    );
    // The robot saw no command outside its position or velocity limits.
    assert!(
        d.robot().sim().violations().is_empty(),
        "{:?}",
        d.robot().sim().violations()
    );
    let received = by_tick(d.robot().sim(), &g1);
    assert_eq!(received.len(), 18);
    // Accelerating from rest: the first step of an arm joint is one acceleration step
    // (a_max / rate^2 = 31.4 / 900 rad), not the velocity limit (3.14 / 30).
    let v_max = g1.joints().next().unwrap().max_velocity;
    let first = received[0].1[0];
    assert!((first - v_max / 0.1 / 900.0).abs() < 1e-12, "{first}");
    // The e-stop stays latched: a second episode sends nothing.
    let again = d.run_episode(&mut policy, 8, 1000, &mut ()).unwrap();
    assert_eq!(again.steps, 0);
    assert!(again.stopped.unwrap().contains("e-stop"));
    let (_, path) = d.finish().unwrap();
    let path = path.unwrap();
    // The deploy log holds exactly what the robot received, tick by tick.
    let rec = read_recording(&path, &layout(&g1)).unwrap();
    assert_eq!(rec.instruction, "Wave.");
    assert!(rec.frames.len() >= received.len());
    for (k, (frame, (_, want))) in rec.frames.iter().zip(&received).enumerate() {
        let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        assert_eq!(frame.action, want, "tick {k}");
    }
    let ev = events(&path);
    let kinds: Vec<&str> = ev.iter().map(|e| e["event"].as_str().unwrap()).collect();
    assert!(kinds.contains(&"limited"), "{kinds:?}");
    let refused: Vec<_> = ev.iter().filter(|e| e["event"] == "refused").collect();
    assert_eq!(refused.len(), 2, "{ev:?}");
    assert!(
        refused[0]["reason"]
            .as_str()
            .unwrap()
            .contains("`right_gripper`: non-finite")
    );
    assert!(
        refused[1]["reason"]
            .as_str()
            .unwrap()
            .contains("e-stop engaged")
    );
}

#[test]
fn a_stalled_observation_stream_holds_then_stops_at_the_deadlines() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = Embodiment::agibot_g1();
    let safety = SafetyConfig {
        hold_after_ms: 100,
        stop_after_ms: 300,
        ..SafetyConfig::default()
    };
    // The robot goes silent at its 12th tick (it answers the commands of the first 11).
    let k = 12u64;
    let robot = LocalSimG1::new(SimG1::new(g1.clone()).unwrap().stall_after(k));
    let mut d = Deployment::new(
        g1.clone(),
        safety.clone(),
        robot,
        Some(McapLog::create(&path).unwrap()),
        SteppedClock::new(),
    )
    .unwrap();
    d.write_metadata("task", task_metadata()).unwrap();
    // A slow wave, well inside the limits.
    let wave: Vec<Vec<f32>> = (0..10).map(|i| vec![0.002 * i as f32; 16]).collect();
    let mut policy = Scripted::new(vec![wave]);
    let out = d.run_episode(&mut policy, 10_000, 1000, &mut ()).unwrap();
    // The answer to tick t's commands is read at tick t + 1: the last fresh observation is
    // read at tick k - 1. Tick t holds once (t - k + 1) periods reach hold_after, and stops
    // once they reach stop_after.
    let p = g1.period_ns();
    let first_at = |deadline_ms: u64| {
        (k..)
            .find(|t| (t - (k - 1)) * p >= deadline_ms * 1_000_000)
            .unwrap()
    };
    let (hold_tick, stop_tick) = (first_at(100), first_at(300));
    assert_eq!(out.steps as u64, hold_tick, "{out:?}");
    assert_eq!(out.holds as u64, stop_tick - hold_tick, "{out:?}");
    assert!(
        out.stopped.as_deref().unwrap().contains("watchdog"),
        "{out:?}"
    );
    assert!(d.sink().is_estopped());
    let received = by_tick(d.robot().sim(), &g1);
    assert_eq!(
        received.len() as u64,
        stop_tick,
        "one command set per tick until the stop"
    );
    let last_policy = &received[hold_tick as usize - 1].1;
    for (t, (stamp, pos)) in received.iter().enumerate().skip(hold_tick as usize) {
        assert_eq!(pos, last_policy, "tick {t} holds the last safe position");
        assert_eq!(*stamp, t as u64 * p);
    }
    assert!(d.robot().sim().violations().is_empty());
    let (_, path) = d.finish().unwrap();
    let ev = events(&path.unwrap());
    let hold = ev.iter().find(|e| e["event"] == "hold").unwrap();
    let stop = ev.iter().find(|e| e["event"] == "stop").unwrap();
    assert_eq!(hold["tick"].as_u64(), Some(hold_tick));
    assert_eq!(stop["tick"].as_u64(), Some(stop_tick));
    assert!(stop["age_ms"].as_f64().unwrap() >= 300.0);
}

#[test]
fn the_same_loop_drives_the_simulated_g1_over_udp() {
    let g1 = Embodiment::agibot_g1();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = socket.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (sim, stop) = (SimG1::new(g1.clone()).unwrap(), Arc::clone(&stop));
        std::thread::spawn(move || sim.serve_udp(socket, &stop))
    };
    let robot = UdpRobot::connect(&addr, &g1).unwrap();
    let clock = SystemClock::start();
    // A generous watchdog: the test machine may be loaded.
    let safety = SafetyConfig {
        hold_after_ms: 2000,
        stop_after_ms: 4000,
        ..SafetyConfig::default()
    };
    let mut d = Deployment::new(g1.clone(), safety, robot, None, clock).unwrap();
    let target: Vec<Vec<f32>> = vec![vec![0.3; 16]; 10];
    let mut policy = Scripted::new(vec![target]);
    let out = d.run_episode(&mut policy, 1, 30, &mut ()).unwrap();
    assert_eq!(out.steps, 30, "{out:?}");
    assert!(out.stopped.is_none());
    // The policy saw the robot's joint states over the link (after the first chunk, the
    // positions it had commanded).
    assert!(policy.seen.len() >= 3);
    assert!(policy.seen.last().unwrap().state.iter().all(|&v| v > 0.0));
    let sent = d.sink().last_command().to_vec();
    let _ = d.finish().unwrap();
    // Let the last datagrams arrive, then stop the simulator.
    std::thread::sleep(std::time::Duration::from_millis(200));
    stop.store(true, Ordering::SeqCst);
    let sim = server.join().unwrap().unwrap();
    assert!(sim.violations().is_empty(), "{:?}", sim.violations());
    assert_eq!(sim.received().len(), 30 * g1.groups.len());
    assert_eq!(sim.positions(), sent.as_slice());
}
