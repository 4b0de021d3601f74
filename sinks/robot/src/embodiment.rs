//! Robot embodiments: joints, limits, command topics and the mapping from a policy's action
//! vector to joints, loadable from TOML, with the AgiBot G1 built in.

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};
// The G1's joints as AgiBot World's recordings name them (said once, in stellar-data).
use stellar_data::g1::{G1_GRIPPERS, G1_LEFT_ARM, G1_RIGHT_ARM};

use crate::error::{Error, Result};

/// One actuated joint and its limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joint {
    /// Joint name as the robot's bridge knows it (URDF joint name).
    pub name: String,
    /// Lowest commandable position (rad for revolute joints, normalised for grippers).
    pub lower: f64,
    /// Highest commandable position.
    pub upper: f64,
    /// Largest speed a command may ask for, in position units per second.
    pub max_velocity: f64,
    /// Largest acceleration a command may ask for, in position units per second squared:
    /// the change of a joint's step between two control ticks is at most
    /// `max_acceleration / control_rate_hz²`. Absent: the safety configuration's
    /// `velocity_ramp_s` alone limits it ([`crate::SafetyConfig`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_acceleration: Option<f64>,
    /// Position assumed before the first command (the velocity limit starts from it);
    /// 0 clamped into the limits when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub home: Option<f64>,
}

impl Joint {
    /// The start position: `home`, or 0 clamped into `[lower, upper]`.
    pub fn home_position(&self) -> f64 {
        self.home.unwrap_or(0.0).clamp(self.lower, self.upper)
    }

    /// The acceleration limit a deployment enforces on this joint: the tighter of the
    /// embodiment's `max_acceleration` and `max_velocity / velocity_ramp_s` (a safety
    /// configuration can only tighten the robot's own limit; a ramp of 0 adds none). `None`:
    /// no acceleration limit.
    pub fn acceleration_limit(&self, velocity_ramp_s: f64) -> Option<f64> {
        let from_ramp = (velocity_ramp_s > 0.0).then(|| self.max_velocity / velocity_ramp_s);
        match (self.max_acceleration, from_ramp) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

/// Joints commanded together on one topic (an arm, the grippers).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointGroup {
    /// Group name, e.g. `arm_left`.
    pub name: String,
    /// Command topic, e.g. `/g1/arm_left/joint_command`.
    pub topic: String,
    /// The joints, in the order their positions are sent.
    pub joints: Vec<Joint>,
}

/// A robot: joint groups, control rate, and which joint each action dimension drives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Embodiment {
    /// Robot name, e.g. `agibot-g1`.
    pub name: String,
    /// Control rate: one action row per period.
    pub control_rate_hz: f64,
    /// For each action dimension of the dataset's action vector, the joint it commands.
    /// Joints not listed hold their last command.
    pub action_layout: Vec<String>,
    /// The joint groups, one command topic each.
    pub groups: Vec<JointGroup>,
}

/// `(lower, upper)` in rad of the left arm's joints 1-7; the right arm mirrors joint 2.
// The URDF states 3.14 (not π); keep its value exactly.
#[allow(clippy::approx_constant)]
const G1_LEFT_LIMITS: [(f64, f64); 7] = [
    (-3.14, 3.14),
    (-2.09, 1.48),
    (-3.10, 3.10),
    (-1.48, 1.48),
    (-3.10, 3.10),
    (-1.74, 1.74),
    (-3.10, 3.10),
];
/// URDF velocity limit of every arm joint, rad/s (3.14 as written there, not π).
#[allow(clippy::approx_constant)]
const G1_ARM_VELOCITY: f64 = 3.14;
/// Gripper speed limit in normalised units per second (configurable default: not published).
const G1_GRIPPER_VELOCITY: f64 = 2.0;
/// How long a G1 joint takes at least from rest to its velocity limit, in seconds: the
/// URDF gives no acceleration limits, so the built-in G1's are `max_velocity / 0.1 s`
/// (31.4 rad/s² for the arms, 20 /s² for the grippers), a configurable default.
const G1_RAMP_S: f64 = 0.1;

impl Embodiment {
    /// The AgiBot G1 (Genie G1) dual-arm robot with two Omnipicker grippers.
    ///
    /// Sources:
    /// - Joint names and position / velocity limits: the G1 URDF of AgiBot's Genie Sim
    ///   (`AgibotTech/genie_sim`, `source/data_collection/config/robot_cfg/G1/G1_omnipicker_fixed.urdf`):
    ///   arm joints `idx21_arm_l_joint1..7` and `idx61_arm_r_joint1..7`, limits
    ///   ±3.14, [-2.09, 1.48] (right: [-1.48, 2.09]), ±3.10, ±1.48, ±3.10, ±1.74, ±3.10 rad,
    ///   3.14 rad/s each.
    /// - Action layout: AgiBot World's LeRobot conversion (robot type `AgiBot_A2D`), whose
    ///   action is the 14 arm joint positions (`left_joint_0..6`, `right_joint_0..6`) followed
    ///   by the 2 effector positions (`left_gripper`, `right_gripper`); 30 fps, used here as
    ///   the control rate.
    /// - Grippers: commanded as the dataset's normalised effector position in [0, 1]
    ///   (configurable default; the URDF's driven finger joint `idx41_gripper_l_outer_joint1`
    ///   spans 0 to π/4 rad, which a bridge maps to). The gripper speed limit (2 /s) is a
    ///   configurable default: no published value was found.
    /// - Acceleration limits: not in the URDF; each joint may reach its velocity limit from
    ///   rest in no less than 0.1 s (31.4 rad/s² for the arms, 20 /s² for the grippers), a
    ///   configurable default that `stellar sim-g1` enforces as the robot's own.
    pub fn agibot_g1() -> Self {
        let arm = |names: [&str; 7], mirror: bool| -> Vec<Joint> {
            names
                .iter()
                .zip(G1_LEFT_LIMITS)
                .map(|(name, (lo, hi))| {
                    // The right arm's URDF mirrors only joint 2's range.
                    let (lower, upper) = if mirror && name.ends_with("joint2") {
                        (-hi, -lo)
                    } else {
                        (lo, hi)
                    };
                    Joint {
                        name: (*name).to_string(),
                        lower,
                        upper,
                        max_velocity: G1_ARM_VELOCITY,
                        max_acceleration: Some(G1_ARM_VELOCITY / G1_RAMP_S),
                        home: None,
                    }
                })
                .collect()
        };
        let gripper = |name: &str| Joint {
            name: name.to_string(),
            lower: 0.0,
            upper: 1.0,
            max_velocity: G1_GRIPPER_VELOCITY,
            max_acceleration: Some(G1_GRIPPER_VELOCITY / G1_RAMP_S),
            home: None,
        };
        let groups = vec![
            JointGroup {
                name: "arm_left".into(),
                topic: "/g1/arm_left/joint_command".into(),
                joints: arm(G1_LEFT_ARM, false),
            },
            JointGroup {
                name: "arm_right".into(),
                topic: "/g1/arm_right/joint_command".into(),
                joints: arm(G1_RIGHT_ARM, true),
            },
            JointGroup {
                name: "gripper".into(),
                topic: "/g1/gripper/command".into(),
                joints: G1_GRIPPERS.into_iter().map(gripper).collect(),
            },
        ];
        let action_layout = groups
            .iter()
            .flat_map(|g| g.joints.iter().map(|j| j.name.clone()))
            .collect();
        Self {
            name: "agibot-g1".into(),
            control_rate_hz: 30.0,
            action_layout,
            groups,
        }
    }

    /// Parses a TOML description (`origin` names it in errors) and validates it.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self> {
        let e: Self = toml::from_str(text).map_err(|source| Error::Toml {
            path: origin.to_path_buf(),
            source: Box::new(source),
        })?;
        e.validate_as(&origin.display().to_string())?;
        Ok(e)
    }

    /// Loads and validates a TOML description from `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            action: "read embodiment",
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// The description as TOML (e.g. to write the built-in G1 out and edit it).
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::Config {
            origin: self.name.clone(),
            field: String::new(),
            message: format!("cannot serialise: {e}"),
        })
    }

    /// Checks every value: finite positive rate, unique joint names, `lower <= upper`,
    /// positive speed and acceleration limits, `home` within limits, topics that are ROS names, and an action
    /// layout of known joints each at most once.
    pub fn validate(&self) -> Result<()> {
        self.validate_as("built-in")
    }

    fn validate_as(&self, origin: &str) -> Result<()> {
        let bad = |field: String, message: String| Error::Config {
            origin: origin.to_string(),
            field,
            message,
        };
        if self.name.trim().is_empty() {
            return Err(bad("name".into(), "is empty".into()));
        }
        if !(self.control_rate_hz.is_finite() && self.control_rate_hz > 0.0) {
            return Err(bad(
                "control_rate_hz".into(),
                format!("must be a positive number, got {}", self.control_rate_hz),
            ));
        }
        if self.groups.is_empty() {
            return Err(bad(
                "groups".into(),
                "needs at least one joint group".into(),
            ));
        }
        let mut names = BTreeSet::new();
        let mut topics = BTreeSet::new();
        for (g, group) in self.groups.iter().enumerate() {
            if !group.topic.starts_with('/') || group.topic.contains(char::is_whitespace) {
                return Err(bad(
                    format!("groups[{g}].topic"),
                    format!("`{}` is not an absolute ROS topic name", group.topic),
                ));
            }
            if !topics.insert(group.topic.as_str()) {
                return Err(bad(
                    format!("groups[{g}].topic"),
                    format!("`{}` is used by two groups", group.topic),
                ));
            }
            if group.joints.is_empty() {
                return Err(bad(format!("groups[{g}].joints"), "is empty".into()));
            }
            for (j, joint) in group.joints.iter().enumerate() {
                let field = |f: &str| format!("groups[{g}].joints[{j}].{f}");
                if !names.insert(joint.name.as_str()) {
                    return Err(bad(
                        field("name"),
                        format!("joint `{}` appears twice", joint.name),
                    ));
                }
                if !(joint.lower.is_finite()
                    && joint.upper.is_finite()
                    && joint.lower <= joint.upper)
                {
                    return Err(bad(
                        field("lower"),
                        format!(
                            "joint `{}`: limits [{}, {}] must be finite with lower <= upper",
                            joint.name, joint.lower, joint.upper
                        ),
                    ));
                }
                if !(joint.max_velocity.is_finite() && joint.max_velocity > 0.0) {
                    return Err(bad(
                        field("max_velocity"),
                        format!(
                            "joint `{}`: must be a positive number, got {}",
                            joint.name, joint.max_velocity
                        ),
                    ));
                }
                if let Some(a) = joint.max_acceleration
                    && !(a.is_finite() && a > 0.0)
                {
                    return Err(bad(
                        field("max_acceleration"),
                        format!("joint `{}`: must be a positive number, got {a}", joint.name),
                    ));
                }
                if let Some(h) = joint.home
                    && !(h.is_finite() && joint.lower <= h && h <= joint.upper)
                {
                    return Err(bad(
                        field("home"),
                        format!(
                            "joint `{}`: {h} is outside [{}, {}]",
                            joint.name, joint.lower, joint.upper
                        ),
                    ));
                }
            }
        }
        if self.action_layout.is_empty() {
            return Err(bad("action_layout".into(), "is empty".into()));
        }
        let mut seen = BTreeSet::new();
        for (i, name) in self.action_layout.iter().enumerate() {
            if !names.contains(name.as_str()) {
                return Err(bad(
                    format!("action_layout[{i}]"),
                    format!("unknown joint `{name}`"),
                ));
            }
            if !seen.insert(name.as_str()) {
                return Err(bad(
                    format!("action_layout[{i}]"),
                    format!("joint `{name}` is listed twice"),
                ));
            }
        }
        Ok(())
    }

    /// Every joint, groups in order.
    pub fn joints(&self) -> impl Iterator<Item = &Joint> {
        self.groups.iter().flat_map(|g| g.joints.iter())
    }

    /// The command topics, groups in order (what a fleet reader uses as action topics).
    pub fn command_topics(&self) -> Vec<String> {
        self.groups.iter().map(|g| g.topic.clone()).collect()
    }

    /// Control period in whole nanoseconds.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.control_rate_hz).round() as u64
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn g1_default_is_valid_and_has_two_seven_dof_arms() {
        let g1 = Embodiment::agibot_g1();
        g1.validate().unwrap();
        assert_eq!(g1.groups[0].joints.len(), 7);
        assert_eq!(g1.groups[1].joints.len(), 7);
        assert_eq!(g1.action_layout.len(), 16);
        let r2 = &g1.groups[1].joints[1];
        assert_eq!(
            (r2.name.as_str(), r2.lower, r2.upper),
            ("idx62_arm_r_joint2", -1.48, 2.09)
        );
        assert_eq!(g1.period_ns(), 33_333_333);
    }

    #[test]
    fn toml_round_trip_gives_the_same_embodiment() {
        let g1 = Embodiment::agibot_g1();
        let text = g1.to_toml_string().unwrap();
        let back = Embodiment::from_toml_str(&text, Path::new("g1.toml")).unwrap();
        assert_eq!(back, g1);
    }

    #[test]
    fn unknown_key_names_the_file_and_key() {
        let text = Embodiment::agibot_g1().to_toml_string().unwrap().replace(
            "control_rate_hz = 30.0",
            "control_rate_hz = 30.0\ncontrol_rte = 5",
        );
        let err = Embodiment::from_toml_str(&text, Path::new("robots/g1.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("robots/g1.toml") && err.contains("control_rte"),
            "{err}"
        );
    }

    #[test]
    // The G1's limits are written 3.14 as in its URDF, not π.
    #[allow(clippy::approx_constant)]
    fn the_acceleration_limit_is_the_embodiments_and_a_ramp_only_tightens_it() {
        let g1 = Embodiment::agibot_g1();
        let arm = g1.joints().next().unwrap();
        let gripper = g1.joints().last().unwrap();
        assert_eq!(arm.max_acceleration, Some(3.14 / 0.1));
        assert_eq!(gripper.max_acceleration, Some(2.0 / 0.1));
        // The default ramp (0.1 s) is the G1's own limit; a longer one tightens it, a
        // shorter one does not loosen it, 0 leaves the robot's own.
        assert_eq!(arm.acceleration_limit(0.1), Some(3.14 / 0.1));
        assert_eq!(arm.acceleration_limit(0.5), Some(3.14 / 0.5));
        assert_eq!(arm.acceleration_limit(0.01), Some(3.14 / 0.1));
        assert_eq!(arm.acceleration_limit(0.0), Some(3.14 / 0.1));
        // A joint without its own limit: the ramp's, or none.
        let bare = Joint {
            max_acceleration: None,
            ..arm.clone()
        };
        assert_eq!(bare.acceleration_limit(0.2), Some(3.14 / 0.2));
        assert_eq!(bare.acceleration_limit(0.0), None);
        let mut bad = Embodiment::agibot_g1();
        bad.groups[2].joints[1].max_acceleration = Some(-1.0);
        let err = bad.validate().unwrap_err().to_string();
        assert!(
            err.contains("groups[2].joints[1].max_acceleration"),
            "{err}"
        );
    }

    #[test]
    fn inverted_limits_name_the_field() {
        let mut g1 = Embodiment::agibot_g1();
        g1.groups[1].joints[3].lower = 2.0;
        let err = g1.validate().unwrap_err().to_string();
        assert!(err.contains("groups[1].joints[3].lower"), "{err}");
        let mut g1 = Embodiment::agibot_g1();
        g1.action_layout[2] = "elbow".into();
        let err = g1.validate().unwrap_err().to_string();
        assert!(
            err.contains("action_layout[2]") && err.contains("elbow"),
            "{err}"
        );
    }
}
