#![allow(clippy::unwrap_used)]
//! The kinematic G1 as a judge of what reaches it: every command, the first included, is
//! checked for position, speed and acceleration (from rest at its start pose); it starts away
//! from home when told to, refusing a pose outside its limits; its state stamps always
//! advance, and its faults (frozen, NaN, garbled) look to the robot link as a faulty bridge's
//! would.

use stellar_robot::{Embodiment, Error, JointCommand, LocalSimG1, Robot, SimG1, StateFault, wire};

const ARM_LEFT: &str = "/g1/arm_left/joint_command";
/// A 30 Hz control period in ns, rounded as the embodiment's.
const PERIOD: u64 = 33_333_333;

/// The left arm commanded to `positions` at `stamp_ns`, as a datagram.
fn left_arm(sim: &mut SimG1, stamp_ns: u64, positions: [f64; 7]) {
    let g1 = Embodiment::agibot_g1();
    let command = JointCommand {
        topic: ARM_LEFT.into(),
        stamp_ns,
        names: g1.groups[0].joints.iter().map(|j| j.name.clone()).collect(),
        positions: positions.to_vec(),
    };
    sim.handle(&wire::command_datagram(&command).unwrap())
        .unwrap();
}

/// One control period's acceleration step of the G1's arm joints: a_max / 30².
fn accel_step() -> f64 {
    let g1 = Embodiment::agibot_g1();
    g1.joints().next().unwrap().max_acceleration.unwrap() / 900.0
}

fn sim() -> SimG1 {
    SimG1::new(Embodiment::agibot_g1()).unwrap()
}

#[test]
fn the_first_command_is_checked_for_speed_and_acceleration() {
    // From home (0) to 3.0 rad in the first command: 90 rad/s over a period.
    let mut s = sim();
    left_arm(&mut s, 0, [3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(s.violations().len(), 2, "{:?}", s.violations());
    assert!(
        s.violations()[0].contains("idx21_arm_l_joint1") && s.violations()[0].contains("speed")
    );
    assert!(s.violations()[1].contains("acceleration"));
    // 0.05 rad from rest: 1.5 rad/s is within the speed limit, 45 rad/s² is not within the
    // acceleration limit (31.4).
    let mut s = sim();
    left_arm(&mut s, 0, [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(s.violations().len(), 1, "{:?}", s.violations());
    assert!(
        s.violations()[0].contains("acceleration 45"),
        "{:?}",
        s.violations()
    );
    // One acceleration step from rest, then speeding up by no more than one per tick: clean.
    let mut s = sim();
    let a = accel_step();
    let mut p = 0.0;
    for k in 1..=3u64 {
        p += k as f64 * a;
        left_arm(&mut s, (k - 1) * PERIOD, [p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }
    assert!(s.violations().is_empty(), "{:?}", s.violations());
    // Stopping at once from 3 steps' speed is a deceleration the limit forbids.
    left_arm(&mut s, 3 * PERIOD, [p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!(
        s.violations()[0].contains("acceleration"),
        "{:?}",
        s.violations()
    );
}

#[test]
fn a_command_sooner_than_a_period_is_judged_over_its_own_interval_and_a_late_one_over_a_period() {
    let mut s = sim();
    let a = accel_step();
    left_arm(&mut s, 0, [a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    // 2a more after a tenth of a period: 2a / (T / 10) = 18.8 rad/s.
    left_arm(&mut s, PERIOD / 10, [3.0 * a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!(s.violations()[0].contains("speed"), "{:?}", s.violations());
    // 0.2 rad a second after the last: the robot gets there within a period (6 rad/s).
    let mut s = sim();
    left_arm(&mut s, 0, [0.0; 7]);
    left_arm(&mut s, 30 * PERIOD, [0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!(
        s.violations().iter().any(|v| v.contains("speed")),
        "{:?}",
        s.violations()
    );
    // A command not after the joint's last one is out of order.
    let mut s = sim();
    left_arm(&mut s, PERIOD, [0.0; 7]);
    left_arm(&mut s, PERIOD, [0.0; 7]);
    assert!(
        s.violations()[0].contains("not after"),
        "{:?}",
        s.violations()
    );
}

#[test]
fn it_starts_at_rest_away_from_home_and_judges_the_first_command_from_there() {
    let pose = SimG1::parse_pose("idx21_arm_l_joint1=0.8, idx24_arm_l_joint4=-1.2").unwrap();
    let mut s = sim().start_at(&pose).unwrap();
    assert_eq!(s.positions()[0], 0.8);
    assert_eq!(s.positions()[3], -1.2);
    assert_eq!(s.positions()[1], 0.0);
    // Its state says so, at full precision.
    let mut link = LocalSimG1::new(s.clone());
    let first = link.start_episode(0).unwrap().unwrap();
    assert!(
        first
            .pose
            .contains(&("idx21_arm_l_joint1".to_string(), 0.8))
    );
    assert_eq!(first.state[3], -1.2f32);
    // Home from there is a jump; one acceleration step from there is not.
    left_arm(&mut s, 0, [0.0; 7]);
    assert!(
        s.violations()
            .iter()
            .any(|v| v.contains("idx21") && v.contains("speed"))
    );
    let mut s = sim().start_at(&pose).unwrap();
    let a = accel_step();
    left_arm(&mut s, 0, [0.8 - a, 0.0, 0.0, -1.2 + a, 0.0, 0.0, 0.0]);
    assert!(s.violations().is_empty(), "{:?}", s.violations());
}

#[test]
fn a_start_pose_outside_the_limits_or_malformed_is_refused_naming_it() {
    let refused = |text: &str| -> String {
        match SimG1::parse_pose(text).and_then(|p| sim().start_at(&p)) {
            Ok(_) => panic!("{text} accepted"),
            Err(e) => e.to_string(),
        }
    };
    let err = refused("idx24_arm_l_joint4=2.0");
    assert!(
        err.contains("idx24_arm_l_joint4") && err.contains("outside [-1.48, 1.48]"),
        "{err}"
    );
    let err = refused("elbow=0.1");
    assert!(
        err.contains("elbow") && err.contains("no such joint"),
        "{err}"
    );
    let err = refused("left_gripper=NaN");
    assert!(err.contains("left_gripper"), "{err}");
    let err = refused("left_gripper=0.2,left_gripper=0.3");
    assert!(err.contains("twice"), "{err}");
    let err = refused("left_gripper:0.2");
    assert!(
        err.contains("left_gripper:0.2") && err.contains("NAME=VALUE"),
        "{err}"
    );
    let err = refused("left_gripper=half");
    assert!(err.contains("not a number"), "{err}");
    assert_eq!("freeze".parse::<StateFault>(), Ok(StateFault::Freeze));
    assert!("melt".parse::<StateFault>().unwrap_err().contains("melt"));
}

#[test]
fn its_state_stamps_always_advance_and_a_frozen_stream_repeats_one() {
    // Frozen once commands of 3 ticks have arrived: the answers to ticks 0 and 1 are fresh.
    let mut link = LocalSimG1::new(sim().fault_after(3, StateFault::Freeze));
    // Two hellos before any command: two readings, two stamps.
    let a = link.start_episode(0).unwrap().unwrap().stamp_ns;
    let b = link.start_episode(0).unwrap().unwrap().stamp_ns;
    assert!(b > a, "{a} then {b}");
    let mut stamps = vec![b];
    let mut states = Vec::new();
    for tick in 0..4u64 {
        // A tick's command at stamp 0 too (a stepped clock's first): still a later reading.
        let g1 = Embodiment::agibot_g1();
        for g in &g1.groups {
            use stellar_robot::CommandTransport;
            link.send(&JointCommand {
                topic: g.topic.clone(),
                stamp_ns: tick * PERIOD,
                names: g.joints.iter().map(|j| j.name.clone()).collect(),
                positions: vec![0.0; g.joints.len()],
            })
            .unwrap();
        }
        let o = link.poll().unwrap().unwrap();
        stamps.push(o.stamp_ns);
        states.push(o);
    }
    // Ticks 0 and 1 answered afresh; ticks 2 and 3 with tick 1's state again.
    assert!(stamps[1] > stamps[0] && stamps[2] > stamps[1], "{stamps:?}");
    assert_eq!(stamps[3], stamps[2], "{stamps:?}");
    assert_eq!(stamps[4], stamps[2], "{stamps:?}");
    assert_eq!(states[2], states[1]);
    assert_eq!(states[3], states[1]);
}

#[test]
fn nan_and_garbled_states_reach_the_link_as_bad_states() {
    for (fault, says) in [
        (StateFault::NonFinite, "non-finite position NaN"),
        (StateFault::Garbled, "/joint_states"),
    ] {
        let mut link = LocalSimG1::new(sim().fault_after(0, fault));
        match link.start_episode(0) {
            Err(Error::BadState(m)) => assert!(m.contains(says), "{fault:?}: {m}"),
            other => panic!("{fault:?}: {other:?}"),
        }
    }
    // Stalled from the start: no state at all.
    let mut link = LocalSimG1::new(sim().stall_after(0));
    assert!(link.start_episode(0).unwrap().is_none());
}
