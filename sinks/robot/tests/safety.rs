#![allow(clippy::unwrap_used)]
//! The safety layer on a two-joint embodiment with round numbers: clamping, the per-step
//! velocity limit, the acceleration limit (the embodiment's, tightened by the configuration's
//! ramp), anchoring at a measured pose, braking holds, NaN rejection and the e-stop, checked
//! against hand-computed commands.

use stellar_robot::{
    ChunkReport, Embodiment, Error, Joint, JointGroup, MemoryTransport, RobotSink, SafetyConfig,
    SafetyLayer,
};

/// Joint `a` in [-1, 1] at 2 /s, joint `b` in [0, 0.5] at 10 /s, 10 Hz: per-step maxima 0.2
/// and 1.0.
fn two_joints() -> Embodiment {
    let joint = |name: &str, lower, upper, max_velocity| Joint {
        name: name.into(),
        lower,
        upper,
        max_velocity,
        max_acceleration: None,
        home: None,
    };
    Embodiment {
        name: "test".into(),
        control_rate_hz: 10.0,
        action_layout: vec!["a".into(), "b".into()],
        groups: vec![JointGroup {
            name: "arm".into(),
            topic: "/t/arm".into(),
            joints: vec![joint("a", -1.0, 1.0, 2.0), joint("b", 0.0, 0.5, 10.0)],
        }],
    }
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
}

#[test]
fn targets_are_clamped_to_the_limits() {
    let mut s = SafetyLayer::new(&two_joints());
    // b: 3.0 -> 0.5 (limit, within its 1.0 per-step budget); a: 0.1 untouched.
    let c = s.apply(0, 0, &[0.1, 3.0]).unwrap();
    assert!(close(&c.positions, &[0.1, 0.5]), "{:?}", c.positions);
    assert_eq!(c.clamped, vec![1]);
    assert!(c.rate_limited.is_empty());
    let c = s.apply(1, 1, &[0.1, -4.0]).unwrap();
    assert!(close(&c.positions, &[0.1, 0.0]));
    assert_eq!(c.clamped, vec![1]);
}

#[test]
fn velocity_limit_cuts_each_step_against_the_last_command() {
    let mut s = SafetyLayer::new(&two_joints());
    // a wants 1.0 from 0.0: 0.2 per step -> 0.2, 0.4, 0.6, 0.8, 1.0, then holds.
    let mut got = Vec::new();
    for step in 0..6 {
        got.push(s.apply(step, 0, &[1.0, 0.0]).unwrap().positions[0]);
    }
    assert!(close(&got, &[0.2, 0.4, 0.6, 0.8, 1.0, 1.0]), "{got:?}");
    // Going back down is limited the same way, and a clamped target is limited after clamping.
    let c = s.apply(6, 0, &[-5.0, 0.0]).unwrap();
    assert!(close(&c.positions, &[0.8, 0.0]), "{:?}", c.positions);
    assert_eq!(
        (c.clamped.clone(), c.rate_limited.clone()),
        (vec![0], vec![0])
    );
}

#[test]
fn nan_is_rejected_naming_step_and_joint_and_engages_the_estop() {
    let mut sink = RobotSink::new(two_joints(), MemoryTransport::default()).unwrap();
    sink.send_chunk(&[vec![0.1, 0.1]]).unwrap();
    let err = sink
        .send_chunk(&[vec![0.1, 0.1], vec![0.1, f32::NAN]])
        .unwrap_err();
    match &err {
        Error::NonFinite {
            step, row, joint, ..
        } => assert_eq!((*step, *row, joint.as_str()), (2, 1, "b")),
        other => panic!("expected NonFinite, got {other}"),
    }
    assert!(err.to_string().contains("step 2") && err.to_string().contains("`b`"));
    // Nothing of the bad chunk was sent, and the sink now refuses good chunks too.
    assert!(sink.is_estopped());
    assert!(matches!(
        sink.send_chunk(&[vec![0.0, 0.0]]),
        Err(Error::EStopped { .. })
    ));
    let t = sink.finish().unwrap();
    assert_eq!(t.commands.len(), 1);
}

#[test]
fn infinity_in_the_safety_layer_itself_is_rejected() {
    let mut s = SafetyLayer::new(&two_joints());
    let err = s.apply(4, 0, &[f64::INFINITY, 0.0]).unwrap_err();
    assert!(matches!(err, Error::NonFinite { step: 4, ref joint, .. } if joint == "a"));
    assert!(s.estop_reason().is_some());
}

#[test]
fn estop_refuses_until_reset_and_reset_reanchors_the_velocity_limit() {
    let mut sink = RobotSink::new(two_joints(), MemoryTransport::default()).unwrap();
    sink.estop("operator pressed stop");
    let err = sink.send_chunk(&[vec![0.0, 0.0]]).unwrap_err();
    assert!(err.to_string().contains("operator pressed stop"), "{err}");
    // A malformed measured state is refused and leaves the e-stop engaged.
    assert!(sink.reset(Some(&[0.0])).is_err());
    assert!(sink.is_estopped());
    // Reset at the robot's measured pose: the next step moves at most 0.2 from 0.9.
    sink.reset(Some(&[0.9, 0.2])).unwrap();
    let report = sink.send_chunk(&[vec![-1.0, 0.2]]).unwrap();
    assert_eq!(
        report,
        ChunkReport {
            steps: 1,
            clamped: 0,
            rate_limited: 1,
            accel_limited: 0,
        }
    );
    // Actions arrive as f32: b is commanded exactly f64::from(0.2f32).
    assert!(close(sink.last_command(), &[0.7, f64::from(0.2f32)]));
    let t = sink.finish().unwrap();
    assert_eq!(t.commands.len(), 1);
    assert_eq!(t.commands[0].stamp_ns, 0);
}

#[test]
fn wrong_action_width_names_the_step() {
    let mut sink = RobotSink::new(two_joints(), MemoryTransport::default()).unwrap();
    let err = sink.send_chunk(&[vec![0.0, 0.0], vec![0.0]]).unwrap_err();
    assert!(matches!(
        err,
        Error::ActionWidth {
            step: 1,
            row: 1,
            expected: 2,
            actual: 1
        }
    ));
    // A width error is the caller's bug, not a dangerous policy: no e-stop.
    assert!(!sink.is_estopped());
}

#[test]
fn joints_outside_the_action_layout_hold_their_command() {
    let mut e = two_joints();
    e.action_layout = vec!["b".into()];
    e.groups[0].joints[0].home = Some(0.3);
    let mut sink = RobotSink::new(e, MemoryTransport::default()).unwrap();
    sink.send_chunk(&[vec![0.4], vec![0.1]]).unwrap();
    let t = sink.finish().unwrap();
    let positions: Vec<Vec<f64>> = t.commands.iter().map(|c| c.positions.clone()).collect();
    let (p4, p1) = (f64::from(0.4f32), f64::from(0.1f32));
    assert_eq!(positions, vec![vec![0.3, p4], vec![0.3, p1]]);
    // 10 Hz: the second step is stamped 100 ms after the first.
    assert_eq!(t.commands[1].stamp_ns - t.commands[0].stamp_ns, 100_000_000);
}

#[test]
fn acceleration_limit_ramps_the_step_up_and_brakes_in_time_for_a_position_limit() {
    // a: 2 /s at 10 Hz, ramp 0.5 s: 4 /s^2, so each step may change by 0.04 more than the last.
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.5,
        ..SafetyConfig::default()
    };
    let mut s = SafetyLayer::with_config(&two_joints(), &cfg);
    let mut got = Vec::new();
    for step in 0..10 {
        let c = s.apply(step, 0, &[1.0, 0.0]).unwrap();
        got.push(c.positions[0]);
        // Ramping up, then braking for the limit: cut by the acceleration limit.
        if step < 4 || (5..8).contains(&step) {
            assert_eq!(c.accel_limited, vec![0], "step {step}");
        }
    }
    // Each tick's step, from rest.
    let steps: Vec<f64> = std::iter::once(0.0)
        .chain(got.iter().scan(0.0, |before, &p| {
            let step = p - *before;
            *before = p;
            Some(step)
        }))
        .collect();
    // Up to the velocity limit (0.2 a step), then down by 0.04 a step to rest at the limit 1.0:
    // it never has to stop at once.
    assert!(
        close(
            &got,
            &[0.04, 0.12, 0.24, 0.40, 0.60, 0.76, 0.88, 0.96, 1.0, 1.0]
        ),
        "{got:?}"
    );
    assert!(
        steps
            .windows(2)
            .all(|w| (w[1] - w[0]).abs() <= 0.04 + 1e-12),
        "{steps:?}"
    );
    // Holding puts the joints at rest: the next step ramps up from 0 again.
    s.hold().unwrap();
    let c = s.apply(10, 0, &[0.0, 0.0]).unwrap();
    assert!(close(&c.positions, &[0.96, 0.0]), "{:?}", c.positions);
}

#[test]
fn without_a_ramp_the_layer_has_no_acceleration_limit() {
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.0,
        ..SafetyConfig::default()
    };
    let mut s = SafetyLayer::with_config(&two_joints(), &cfg);
    let c = s.apply(0, 0, &[1.0, 0.5]).unwrap();
    assert!(close(&c.positions, &[0.2, 0.5]));
    assert!(c.accel_limited.is_empty());
}

#[test]
fn a_tick_that_comes_early_moves_only_that_part_of_a_period_as_far() {
    // a: 0.2 per 100 ms period. Stamps 0, 100 ms, then 110 ms: the third step may move 0.02.
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.1,
        ..SafetyConfig::default()
    };
    let mut sink = RobotSink::new(two_joints(), MemoryTransport::default())
        .unwrap()
        .with_safety(&cfg);
    let ms = 1_000_000;
    sink.send_step_at(&[1.0, 0.0], 0).unwrap();
    sink.send_step_at(&[1.0, 0.0], 100 * ms).unwrap();
    let before = sink.last_command()[0];
    let c = sink.send_step_at(&[1.0, 0.0], 110 * ms).unwrap();
    assert!(
        (c.positions[0] - before - 0.02).abs() < 1e-12,
        "{before} -> {:?}",
        c.positions
    );
    assert_eq!(c.rate_limited, vec![0]);
}

#[test]
fn anchoring_starts_the_layer_at_the_measured_pose_at_rest() {
    // a: 4 /s^2 at 10 Hz (ramp 0.5 s): a first step from rest of at most 0.04.
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.5,
        ..SafetyConfig::default()
    };
    let mut s = SafetyLayer::with_config(&two_joints(), &cfg);
    s.anchor(&[0.7, 0.3]).unwrap();
    assert_eq!(s.last(), &[0.7, 0.3]);
    // Toward 1.0 and back to b's measured 0.3: a moves one acceleration step from 0.7 (from
    // home it would have been 0.04), b stays.
    let c = s.apply(0, 0, &[1.0, 0.3]).unwrap();
    assert!(close(&c.positions, &[0.74, 0.3]), "{:?}", c.positions);
    assert_eq!(c.accel_limited, vec![0]);
    // Pulled toward home from the anchor: the same one step, not a jump to home.
    s.anchor(&[0.7, 0.3]).unwrap();
    let c = s.apply(1, 0, &[0.0, 0.0]).unwrap();
    assert!(close(&c.positions, &[0.66, 0.1]), "{:?}", c.positions);
}

#[test]
fn an_anchor_outside_the_limits_or_not_finite_is_refused_naming_the_joint() {
    let mut s = SafetyLayer::new(&two_joints());
    for (pose, joint) in [
        (vec![1.5, 0.0], "`a`"),
        (vec![0.0, -0.2], "`b`"),
        (vec![f64::NAN, 0.0], "`a`"),
        (vec![0.0, f64::INFINITY], "`b`"),
    ] {
        let err = s.anchor(&pose).unwrap_err();
        assert!(
            matches!(err, Error::Anchor(_)) && err.to_string().contains(joint),
            "{pose:?}: {err}"
        );
        assert!(err.to_string().contains("nothing was sent"), "{err}");
        // Refused: the layer is where it was.
        assert_eq!(s.last(), &[0.0, 0.0]);
    }
    assert!(
        s.anchor(&[0.0])
            .unwrap_err()
            .to_string()
            .contains("1 measured positions")
    );
    // Encoder noise at a hard stop anchors at the limit.
    s.anchor(&[1.0 + 0.5e-3, 0.5]).unwrap();
    assert_eq!(s.last(), &[1.0, 0.5]);
}

#[test]
fn anchoring_does_not_release_the_estop() {
    let mut sink = RobotSink::new(two_joints(), MemoryTransport::default()).unwrap();
    sink.estop("operator pressed stop");
    sink.anchor(&[0.5, 0.2]).unwrap();
    assert!(sink.is_estopped());
    assert!(matches!(
        sink.send_step_at(&[0.5, 0.2], 0),
        Err(Error::EStopped { .. })
    ));
    assert_eq!(sink.last_command(), &[0.5, 0.2]);
}

#[test]
fn a_hold_brings_a_moving_joint_to_rest_within_the_acceleration_limit() {
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.5,
        ..SafetyConfig::default()
    };
    let mut s = SafetyLayer::with_config(&two_joints(), &cfg);
    // a speeds up by 0.04 a step: steps 0.04, 0.08, 0.12.
    for step in 0..3 {
        s.apply(step, 0, &[1.0, 0.0]).unwrap();
    }
    assert!((s.last()[0] - 0.24).abs() < 1e-12);
    // Holding sheds 0.04 of step per tick (0.08, 0.04, then rest), then stays.
    let held: Vec<f64> = (0..4).map(|_| s.hold().unwrap().positions[0]).collect();
    assert!(close(&held, &[0.32, 0.36, 0.36, 0.36]), "{held:?}");
    // Without an acceleration limit a hold stops at once, at the last command.
    let mut s = SafetyLayer::new(&two_joints());
    s.apply(0, 0, &[0.2, 0.0]).unwrap();
    assert!(close(&s.hold().unwrap().positions, &[0.2, 0.0]));
}

#[test]
fn the_embodiments_acceleration_limit_applies_and_a_ramp_only_tightens_it() {
    // a's own limit 1 /s^2 at 10 Hz: 0.01 of step change per tick.
    let mut e = two_joints();
    e.groups[0].joints[0].max_acceleration = Some(1.0);
    let first_step = |ramp: f64, e: &Embodiment| {
        let cfg = SafetyConfig {
            velocity_ramp_s: ramp,
            ..SafetyConfig::default()
        };
        let mut s = SafetyLayer::with_config(e, &cfg);
        s.apply(0, 0, &[1.0, 0.0]).unwrap().positions[0]
    };
    // No ramp: the embodiment's limit alone; a ramp of 0.5 s (4 /s^2) is looser: still 1.
    assert!((first_step(0.0, &e) - 0.01).abs() < 1e-12);
    assert!((first_step(0.5, &e) - 0.01).abs() < 1e-12);
    // A robot that may accelerate at 100 /s^2 under a 0.5 s ramp: the ramp's 4 /s^2.
    e.groups[0].joints[0].max_acceleration = Some(100.0);
    assert!((first_step(0.5, &e) - 0.04).abs() < 1e-12);
    // The G1's own limit reaches the layer with no ramp at all: 31.4 / 30^2 per tick.
    let g1 = Embodiment::agibot_g1();
    let cfg = SafetyConfig {
        velocity_ramp_s: 0.0,
        ..SafetyConfig::default()
    };
    let mut s = SafetyLayer::with_config(&g1, &cfg);
    let c = s.apply(0, 0, &[1.0; 16]).unwrap();
    let a = g1.joints().next().unwrap().max_acceleration.unwrap();
    assert!(
        (c.positions[0] - a / 900.0).abs() < 1e-12,
        "{:?}",
        c.positions
    );
    assert_eq!(c.accel_limited.len(), 16);
}
