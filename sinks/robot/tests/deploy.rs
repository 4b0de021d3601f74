#![allow(clippy::unwrap_used)]
//! The deployment loop on the kinematic G1 over the robot link, on a stepped clock: a stream
//! of out-of-limit and NaN actions reaches the robot clamped or refused, and is logged; a G1
//! started away from home is driven from where it is, no joint faster or harder than its
//! limits on any tick, the first included; without a usable first state nothing starts; a
//! stalled, frozen or reordered observation stream holds, then stops, at the deadlines; a NaN
//! or garbled state holds, is logged and ends the episode; the same loop over UDP to the
//! simulator on its own thread. The deploy log is read back with the workspace's MCAP reader.

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use stellar_mcap::read_recording;
use stellar_robot::{
    ChunkSource, CommandTransport, Deployment, Embodiment, Error, JointCommand, LocalSimG1,
    McapLog, Robot, RobotObservation, SafetyConfig, SimG1, StateFault, SteppedClock, SystemClock,
    UdpRobot,
};

mod common;
use common::{deploy_events, deploy_log_layout, task_metadata};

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
    d.write_metadata("task", task_metadata("Wave.")).unwrap();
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
    let rec = read_recording(&path, &deploy_log_layout(&g1)).unwrap();
    assert_eq!(rec.instruction, "Wave.");
    assert!(rec.frames.len() >= received.len());
    for (k, (frame, (_, want))) in rec.frames.iter().zip(&received).enumerate() {
        let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        assert_eq!(frame.action, want, "tick {k}");
    }
    let ev = deploy_events(&path);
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
    d.write_metadata("task", task_metadata("Wave.")).unwrap();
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
    let ev = deploy_events(&path.unwrap());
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

/// A start pose well away from home on every joint: arms at 70% of one limit or the other,
/// grippers at 0.8.
fn away_from_home(g1: &Embodiment) -> Vec<(String, f64)> {
    g1.joints()
        .enumerate()
        .map(|(i, j)| {
            let p = if j.upper <= 1.0 && j.lower >= 0.0 {
                0.8
            } else if i % 2 == 0 {
                0.7 * j.upper
            } else {
                0.7 * j.lower
            };
            (j.name.clone(), p)
        })
        .collect()
}

#[test]
fn a_g1_started_away_from_home_is_driven_from_where_it_is_within_its_limits() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deploy.mcap");
    let g1 = Embodiment::agibot_g1();
    let pose = away_from_home(&g1);
    let start: Vec<f64> = pose.iter().map(|(_, p)| *p).collect();
    let sim = SimG1::new(g1.clone()).unwrap().start_at(&pose).unwrap();
    let mut d = Deployment::new(
        g1.clone(),
        SafetyConfig::default(),
        LocalSimG1::new(sim),
        Some(McapLog::create(&path).unwrap()),
        SteppedClock::new(),
    )
    .unwrap();
    // The worst case of a safety layer that starts from home: a policy that asks for home.
    let mut policy = Scripted::new(vec![vec![vec![0.0; 16]; 10]]);
    let out = d.run_episode(&mut policy, 0, 60, &mut ()).unwrap();
    assert_eq!((out.steps, out.holds, out.refused), (60, 0, 0), "{out:?}");
    // The policy saw where the robot is.
    let seen: Vec<f32> = start.iter().map(|&p| p as f32).collect();
    assert_eq!(policy.seen[0].state, seen);
    let sim = d.robot().sim();
    assert!(sim.violations().is_empty(), "{:?}", sim.violations());
    // Independently of the robot's own check: every joint's step on every tick, the first
    // (from the start pose) included, is within its speed limit, and the first is one
    // acceleration step from rest.
    let received = by_tick(sim, &g1);
    assert_eq!(received.len(), 60);
    let period = 1.0 / g1.control_rate_hz;
    let joints: Vec<_> = g1.joints().collect();
    let mut before = start.clone();
    for (t, (_, positions)) in received.iter().enumerate() {
        for (j, joint) in joints.iter().enumerate() {
            let step = (positions[j] - before[j]).abs();
            assert!(
                step <= joint.max_velocity * period * (1.0 + 1e-9),
                "tick {t}, `{}`: {step} rad in a period",
                joint.name
            );
        }
        before.clone_from(positions);
    }
    for (j, joint) in joints.iter().enumerate() {
        let first = (received[0].1[j] - start[j]).abs();
        let a_step = joint.max_acceleration.unwrap() * period * period;
        assert!(
            first > 0.0 && first <= a_step * (1.0 + 1e-9),
            "`{}`: first step {first}, acceleration step {a_step}",
            joint.name
        );
    }
    // It got closer to home and the log says where it started.
    let last = &received[59].1;
    assert!(
        last.iter().zip(&start).all(|(l, s)| l.abs() < s.abs()),
        "{last:?}"
    );
    let (_, path) = d.finish().unwrap();
    let ev = deploy_events(&path.unwrap());
    let started = ev.iter().find(|e| e["event"] == "start").unwrap();
    let logged: Vec<f64> = started["start_pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // (serde_json reads floats to within an ulp.)
    assert_eq!(logged.len(), start.len());
    assert!(
        logged
            .iter()
            .zip(&start)
            .all(|(l, s)| (l - s).abs() < 1e-12),
        "{logged:?} vs {start:?}"
    );
}

/// A robot whose states are scripted: the first reports `first_pose`; the answer to the
/// commands of tick `t` is stamped `stamp_of(t)`.
struct ScriptedRobot {
    first_pose: Vec<(String, f64)>,
    stamp_of: fn(u64) -> u64,
    ticks: u64,
    last_stamp: Option<u64>,
    pending: Option<RobotObservation>,
    commands: usize,
}

impl ScriptedRobot {
    fn new(g1: &Embodiment, stamp_of: fn(u64) -> u64) -> Self {
        Self {
            first_pose: g1.joints().map(|j| (j.name.clone(), 0.0)).collect(),
            stamp_of,
            ticks: 0,
            last_stamp: None,
            pending: None,
            commands: 0,
        }
    }

    fn state(&self, stamp_ns: u64, pose: Vec<(String, f64)>) -> RobotObservation {
        RobotObservation {
            stamp_ns,
            state: vec![0.0; 16],
            pose,
            success: false,
            done: false,
        }
    }
}

impl CommandTransport for ScriptedRobot {
    fn send(&mut self, command: &JointCommand) -> stellar_robot::Result<()> {
        self.commands += 1;
        if self.last_stamp != Some(command.stamp_ns) {
            self.last_stamp = Some(command.stamp_ns);
            self.pending = Some(self.state((self.stamp_of)(self.ticks), Vec::new()));
            self.ticks += 1;
        }
        Ok(())
    }

    fn finish(&mut self) -> stellar_robot::Result<()> {
        Ok(())
    }
}

impl Robot for ScriptedRobot {
    fn start_episode(&mut self, _seed: u64) -> stellar_robot::Result<Option<RobotObservation>> {
        Ok(Some(self.state(1_000, self.first_pose.clone())))
    }

    fn poll(&mut self) -> stellar_robot::Result<Option<RobotObservation>> {
        Ok(self.pending.take())
    }

    fn state_names(&self) -> Vec<String> {
        (0..16).map(|i| format!("s{i}")).collect()
    }
}

#[test]
fn without_a_usable_first_state_the_deployment_refuses_to_start_and_sends_nothing() {
    let g1 = Embodiment::agibot_g1();
    let wave = || Scripted::new(vec![vec![vec![0.1; 16]; 10]]);
    let start = |robot: LocalSimG1| {
        let mut d = Deployment::new(
            g1.clone(),
            SafetyConfig::default(),
            robot,
            None,
            SteppedClock::new(),
        )
        .unwrap();
        let err = d.run_episode(&mut wave(), 0, 30, &mut ()).unwrap_err();
        assert!(d.robot().sim().received().is_empty());
        assert!(matches!(err, Error::Anchor(_)), "{err}");
        err.to_string()
    };
    // A robot that never answers.
    let err = start(LocalSimG1::new(
        SimG1::new(g1.clone()).unwrap().stall_after(0),
    ));
    assert!(
        err.contains("no state from the robot") && err.contains("nothing was sent"),
        "{err}"
    );
    // A first state with a NaN.
    let err = start(LocalSimG1::new(
        SimG1::new(g1.clone())
            .unwrap()
            .fault_after(0, StateFault::NonFinite),
    ));
    assert!(
        err.contains("first state is bad") && err.contains("NaN"),
        "{err}"
    );
    // A first state without one of the joints, or with one outside its limits.
    type PoseEdit = fn(&mut Vec<(String, f64)>);
    let cases: [(PoseEdit, &str); 2] = [
        (
            |p| {
                p.remove(15);
            },
            "no position for joint `right_gripper`",
        ),
        (|p| p[3].1 = 2.5, "`idx24_arm_l_joint4` is measured at 2.5"),
    ];
    for (edit, says) in cases {
        let mut robot = ScriptedRobot::new(&g1, |t| 2_000 + t);
        edit(&mut robot.first_pose);
        let mut d = Deployment::new(
            g1.clone(),
            SafetyConfig::default(),
            robot,
            None,
            SteppedClock::new(),
        )
        .unwrap();
        let err = d
            .run_episode(&mut wave(), 0, 30, &mut ())
            .unwrap_err()
            .to_string();
        assert!(err.contains(says), "{err}");
        assert_eq!(d.robot().commands, 0);
    }
}

/// The hold and stop ticks of a stream whose last fresh observation is read at tick
/// `k - 1` (see the stalled stream's test).
fn deadlines(g1: &Embodiment, k: u64, hold_ms: u64, stop_ms: u64) -> (u64, u64) {
    let p = g1.period_ns();
    let first_at = |deadline_ms: u64| {
        (k..)
            .find(|t| (t - (k - 1)) * p >= deadline_ms * 1_000_000)
            .unwrap()
    };
    (first_at(hold_ms), first_at(stop_ms))
}

#[test]
fn a_frozen_or_reordered_state_stream_counts_as_none_so_it_holds_then_stops() {
    let dir = tempfile::tempdir().unwrap();
    let g1 = Embodiment::agibot_g1();
    let safety = SafetyConfig {
        hold_after_ms: 100,
        stop_after_ms: 300,
        ..SafetyConfig::default()
    };
    let k = 12u64;
    let (hold_tick, stop_tick) = deadlines(&g1, k, 100, 300);
    let wave: Vec<Vec<f32>> = (0..10).map(|i| vec![0.002 * i as f32; 16]).collect();
    // A bridge that repeats its last state (same stamp, same positions) from the answer to
    // tick k - 1 on, though it answers every command at once.
    let path = dir.path().join("frozen.mcap");
    let robot = LocalSimG1::new(
        SimG1::new(g1.clone())
            .unwrap()
            .fault_after(k, StateFault::Freeze),
    );
    let mut d = Deployment::new(
        g1.clone(),
        safety.clone(),
        robot,
        Some(McapLog::create(&path).unwrap()),
        SteppedClock::new(),
    )
    .unwrap();
    let out = d
        .run_episode(&mut Scripted::new(vec![wave.clone()]), 0, 1000, &mut ())
        .unwrap();
    assert_eq!(out.steps as u64, hold_tick, "{out:?}");
    assert_eq!(out.holds as u64, stop_tick - hold_tick, "{out:?}");
    let stopped = out.stopped.as_deref().unwrap();
    assert!(
        stopped.contains("watchdog") && stopped.contains("no later than"),
        "{stopped}"
    );
    assert!(d.sink().is_estopped());
    assert!(d.robot().sim().violations().is_empty());
    let (_, path) = d.finish().unwrap();
    let ev = deploy_events(&path.unwrap());
    // One stale event for the whole run of repeats, at the first one.
    let stale: Vec<_> = ev.iter().filter(|e| e["event"] == "stale").collect();
    assert_eq!(stale.len(), 1, "{ev:?}");
    assert_eq!(stale[0]["tick"].as_u64(), Some(k));
    assert_eq!(stale[0]["stamp_ns"], stale[0]["last_stamp_ns"]);

    // Reordered: from the answer to tick k - 1 on, each state is older than the last fresh.
    let robot = ScriptedRobot::new(&g1, |t| {
        let k = 12;
        if t + 1 < k {
            1_000 * (t + 2)
        } else {
            1_000 * k - (t + 2 - k)
        }
    });
    let mut d = Deployment::new(g1.clone(), safety, robot, None, SteppedClock::new()).unwrap();
    let out = d
        .run_episode(&mut Scripted::new(vec![wave]), 0, 1000, &mut ())
        .unwrap();
    assert_eq!(out.steps as u64, hold_tick, "{out:?}");
    assert_eq!(out.holds as u64, stop_tick - hold_tick, "{out:?}");
    assert!(
        out.stopped.as_deref().unwrap().contains("watchdog"),
        "{out:?}"
    );
}

#[test]
fn a_nan_or_garbled_state_holds_is_logged_and_ends_the_episode() {
    let g1 = Embodiment::agibot_g1();
    let k = 8u64;
    for fault in [StateFault::NonFinite, StateFault::Garbled] {
        let dir = tempfile::tempdir().unwrap();
        let robot = LocalSimG1::new(SimG1::new(g1.clone()).unwrap().fault_after(k, fault));
        let mut d = Deployment::new(
            g1.clone(),
            SafetyConfig::default(),
            robot,
            Some(McapLog::create(&dir.path().join("deploy.mcap")).unwrap()),
            SteppedClock::new(),
        )
        .unwrap();
        let wave: Vec<Vec<f32>> = (0..10).map(|i| vec![0.002 * i as f32; 16]).collect();
        let mut policy = Scripted::new(vec![wave]);
        // The answer to tick k - 1 is bad, read at tick k: k steps, one hold, then the end.
        let out = d.run_episode(&mut policy, 0, 1000, &mut ()).unwrap();
        assert_eq!((out.steps as u64, out.holds), (k, 1), "{fault:?}: {out:?}");
        let stopped = out.stopped.clone().unwrap();
        assert!(stopped.contains("bad robot state"), "{fault:?}: {stopped}");
        assert!(d.sink().is_estopped());
        let received = by_tick(d.robot().sim(), &g1);
        assert_eq!(received.len() as u64, k + 1);
        // The hold: the slow wave comes to rest at once, at the last command.
        assert_eq!(received[k as usize].1, received[k as usize - 1].1);
        assert!(d.robot().sim().violations().is_empty());
        // Latched: a second episode does not start moving again.
        let again = d.run_episode(&mut policy, 1, 1000, &mut ());
        assert!(again.is_err() || again.unwrap().steps == 0);
        let (_, path) = d.finish().unwrap();
        let ev = deploy_events(&path.unwrap());
        let bad: Vec<_> = ev.iter().filter(|e| e["event"] == "bad_state").collect();
        assert_eq!(bad.len(), 1, "{fault:?}: {ev:?}");
        assert_eq!(bad[0]["tick"].as_u64(), Some(k));
        assert!(ev.iter().all(|e| e["event"] != "stop"), "{ev:?}");
    }
}

#[test]
fn a_nan_state_over_udp_ends_the_episode_cleanly() {
    let g1 = Embodiment::agibot_g1();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = socket.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let sim = SimG1::new(g1.clone())
            .unwrap()
            .fault_after(10, StateFault::NonFinite);
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || sim.serve_udp(socket, &stop))
    };
    let robot = UdpRobot::connect(&addr, &g1).unwrap();
    let safety = SafetyConfig {
        hold_after_ms: 2000,
        stop_after_ms: 4000,
        ..SafetyConfig::default()
    };
    let mut d = Deployment::new(g1.clone(), safety, robot, None, SystemClock::start()).unwrap();
    let mut policy = Scripted::new(vec![vec![vec![0.2; 16]; 10]]);
    let out = d.run_episode(&mut policy, 0, 100, &mut ()).unwrap();
    let stopped = out.stopped.clone().unwrap_or_default();
    assert!(
        stopped.contains("bad robot state") && stopped.contains("NaN"),
        "{out:?}"
    );
    assert_eq!(out.holds, 1, "{out:?}");
    assert!((10..100).contains(&out.steps), "{out:?}");
    let _ = d.finish().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(200));
    stop.store(true, Ordering::SeqCst);
    let sim = server.join().unwrap().unwrap();
    assert!(sim.violations().is_empty(), "{:?}", sim.violations());
}
