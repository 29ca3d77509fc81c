"""The simulator's own calibration poses: reachable joints (within the model's ranges) where
each wrist camera, through its true mount, sees the board."""

from __future__ import annotations

import numpy as np

from raiden_platform.calibration.detection import BoardDetector
from raiden_platform.devices.sim.calibration_poses import board_views
from raiden_platform.devices.sim.projection import focal_px
from raiden_platform.devices.sim.rig_scene import make_geometric_scene, rig_geometry
from raiden_platform.optics import Intrinsics


def test_generated_poses_show_the_board_to_both_wrists() -> None:
    geometry = rig_geometry(5)
    poses = board_views(geometry, 3, seed=5)
    assert len(poses) == 3
    f = focal_px(320, 56.0)
    intrinsics = Intrinsics(320, 240, f, f, 160, 120)
    detector = BoardDetector(geometry.world.board, np.array(intrinsics.matrix))
    ranges = geometry.arms["left"].joint_ranges
    for side, key in (("left", "follower_l"), ("right", "follower_r")):
        scene = make_geometric_scene(intrinsics, name=f"{side}_wrist", role=f"{side}_wrist",
                                     world_seed=5)  # fmt: skip
        for pose in poses:
            q = np.array(pose[key][:6])
            assert len(pose[key]) == 7
            assert np.all(q >= ranges[:, 0]) and np.all(q <= ranges[:, 1])
            joints = np.array(pose["follower_l"] + pose["follower_r"])
            view = detector.detect(scene.render(joints)[0])
            assert view is not None and view.corner_count >= 20


def test_a_wrist_camera_moves_with_its_own_arm_only() -> None:
    """The camera's pose comes from its side's six joints of the 14 the followers publish."""
    geometry = rig_geometry(5)
    (pose,) = board_views(geometry, 1, seed=6)
    joints = np.array(pose["follower_l"] + pose["follower_r"])
    moved = joints.copy()
    moved[7 + 4] += 0.2  # the right arm's fifth joint
    intrinsics = Intrinsics(320, 240, 300.0, 300.0, 160, 120)
    cameras = {side: make_geometric_scene(intrinsics, name=f"{side}_wrist",
                                          role=f"{side}_wrist", world_seed=5)
               for side in ("left", "right")}  # fmt: skip
    assert np.allclose(cameras["left"].camera_pose(joints), cameras["left"].camera_pose(moved))
    assert not np.allclose(cameras["right"].camera_pose(joints),
                           cameras["right"].camera_pose(moved))  # fmt: skip
    truth = geometry.world_from_wrist_camera("right", joints[7:13])
    assert np.allclose(cameras["right"].camera_pose(joints), truth)
