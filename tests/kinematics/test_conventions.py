"""Our DM driver's joint order and zero against the MuJoCo model's joint ranges: motor ids
1..6 are the model's joint1..joint6, direction +1, zero in the folded rest pose."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.typing import NDArray

from raiden_platform.devices.config import ArmConfig, ArmRole, Side
from raiden_platform.devices.sim.demonstration import JOINT_AMPLITUDE_RAD
from raiden_platform.devices.sim.rig import WORKING_POSE_OFFSET_RAD
from raiden_platform.kinematics.model import ArmKinematics

#: i2rt clips commands this far inside the limits; the model's ranges are that loose.
TOLERANCE_RAD = 0.15


def _follower() -> ArmConfig:
    return ArmConfig(name="f", role=ArmRole.FOLLOWER, side=Side.LEFT, channel="c",
                     gripper_motor="DM4310")  # fmt: skip


def _overlap(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    inside = max(0.0, min(a[1], b[1]) - max(a[0], b[0]))
    return inside / (max(a[1], b[1]) - min(a[0], b[0]))


@pytest.mark.parametrize("model", ["yam_4310_linear", "yam"])
def test_motor_order_is_the_models_joint_order(model: str) -> None:
    arm, config = ArmKinematics.from_model(model), _follower()
    assert config.motor_ids[:6] == (1, 2, 3, 4, 5, 6)
    assert arm.joint_names == ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
    driver = np.column_stack([config.joint_lower_rad, config.joint_upper_rad])
    # Of all 720 ways to pair our six limit ranges with the model's, ours fits best.
    score = {
        order: sum(_overlap(driver[i], arm.joint_ranges[j]) for i, j in enumerate(order))
        for order in itertools.permutations(range(6))
    }
    assert score[tuple(range(6))] == pytest.approx(max(score.values()))
    reversed_score = score[tuple(reversed(range(6)))]
    assert reversed_score < score[tuple(range(6))] - 0.5  # the check can tell


def test_zero_is_the_folded_rest_pose_and_directions_agree() -> None:
    arm, config = ArmKinematics.from_model(), _follower()
    low, high = arm.joint_ranges[:, 0], arm.joint_ranges[:, 1]
    home = np.array(config.home_rad)
    assert np.all(home >= low) and np.all(home <= high)
    # Shoulder and elbow only unfold one way: the model's range starts at zero, and so do
    # ours (direction +1; a mirrored motor would give [-3.6, 0]).
    one_sided = low == 0.0
    assert list(np.flatnonzero(one_sided)) == [1, 2]
    assert np.all(np.array(config.joint_lower_rad)[one_sided] >= -TOLERANCE_RAD)
    assert np.all(np.array(config.joint_upper_rad)[one_sided] > 3.0)
    # Folded at zero: the grasp site sits low and close to the base, far from full reach.
    folded = arm.grasp_poses(home[None])[0, :3, 3]
    unfolded = arm.grasp_poses(np.array([[0.0, 1.6, 1.6, 0.0, 0.0, 0.0]]))[0, :3, 3]
    assert np.linalg.norm(folded) < np.linalg.norm(unfolded)


def test_the_simulated_person_stays_inside_the_model() -> None:
    arm = ArmKinematics.from_model()
    working = WORKING_POSE_OFFSET_RAD
    assert np.all(working - JOINT_AMPLITUDE_RAD >= arm.joint_ranges[:, 0] - TOLERANCE_RAD)
    assert np.all(working + JOINT_AMPLITUDE_RAD <= arm.joint_ranges[:, 1] + TOLERANCE_RAD)
