//! The AgiBot G1's joint names, as AgiBot's Genie Sim G1 model names them: what AgiBot World's
//! recordings hold (`stellar-hdf5`) and what the G1 sink commands (`stellar-robot`), said once
//! so that a policy trained on AgiBot World drives that sink.

/// The left arm's joints, shoulder to wrist.
pub const G1_LEFT_ARM: [&str; 7] = [
    "idx21_arm_l_joint1",
    "idx22_arm_l_joint2",
    "idx23_arm_l_joint3",
    "idx24_arm_l_joint4",
    "idx25_arm_l_joint5",
    "idx26_arm_l_joint6",
    "idx27_arm_l_joint7",
];

/// The right arm's joints, shoulder to wrist.
pub const G1_RIGHT_ARM: [&str; 7] = [
    "idx61_arm_r_joint1",
    "idx62_arm_r_joint2",
    "idx63_arm_r_joint3",
    "idx64_arm_r_joint4",
    "idx65_arm_r_joint5",
    "idx66_arm_r_joint6",
    "idx67_arm_r_joint7",
];

/// The arm joints in AgiBot World's order of `state/joint/position`: the left arm, then the
/// right.
pub const G1_ARM_JOINTS: [&str; 14] = both_arms();

/// The two grippers (left, right), as AgiBot World's `*/effector/position` orders them.
pub const G1_GRIPPERS: [&str; 2] = ["left_gripper", "right_gripper"];

const fn both_arms() -> [&'static str; 14] {
    let mut out = [""; 14];
    let mut i = 0;
    while i < 7 {
        out[i] = G1_LEFT_ARM[i];
        out[i + 7] = G1_RIGHT_ARM[i];
        i += 1;
    }
    out
}
