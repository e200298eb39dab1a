"""The package's kinematics-only urdf/pr2_left_arm.urdf is the left arm of example-robot-data's
full pr2_description/urdf/pr2.urdf: same joints, limits, FK and Jacobian (Pinocchio on the full
URDF is the independent side; our loader reads both)."""
from __future__ import annotations

import numpy as np
from robots import PR2_FULL, PinArm, our_chain, pr2_arm_text, random_configurations

from singularity_monitor import resources
from singularity_monitor.core import kinematics

EXPECTED_JOINTS = ["l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
                   "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint",
                   "l_wrist_roll_joint"]


def test_package_defaults_name_the_arm():
    d = resources.pr2_defaults()
    assert (d["base_link"], d["tip_link"]) == (PR2_FULL.base, PR2_FULL.tip)


def test_left_arm_urdf_equals_the_full_pr2():
    arm = our_chain(pr2_arm_text(), PR2_FULL.base, PR2_FULL.tip)
    full_text = PR2_FULL.text()
    full = our_chain(full_text, PR2_FULL.base, PR2_FULL.tip)
    assert arm.names == full.names == EXPECTED_JOINTS
    assert [j.type for j in arm.joints] == [j.type for j in full.joints]
    assert arm.joints[4].type == arm.joints[6].type == "continuous"
    np.testing.assert_array_equal(arm.lower, full.lower)
    np.testing.assert_array_equal(arm.upper, full.upper)
    np.testing.assert_array_equal(arm.velocity, full.velocity)
    pin = PinArm(full_text, PR2_FULL.base, PR2_FULL.tip, full.names)
    for q in random_configurations(arm, np.random.default_rng(21), 10):
        tip = pin.tip_pose(q)
        np.testing.assert_allclose(kinematics.forward(arm, q)[2], tip, atol=1e-12)
        np.testing.assert_allclose(kinematics.forward(full, q)[2], tip, atol=1e-12)
        for ref in ("spatial", "end_effector"):
            jac = pin.jacobian(q, ref)
            np.testing.assert_allclose(kinematics.jacobian(arm, q, ref), jac, atol=1e-12)
            np.testing.assert_allclose(kinematics.jacobian(full, q, ref), jac, atol=1e-12)
