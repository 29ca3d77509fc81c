"""The lowdim arrays of one WebDataset sample, in upstream's `rd shardify` keys (upstream
study §8.1); their statistics are `shard_stats`.

Per follower side (`left`, `right`; only the sides the rig has), over the window's T steps:

    robot__actual__joint_position__<side>::yam     (T, 7)  measured joints, gripper last
    robot__desired__joint_position__<side>::yam    (T, 7)  commanded joints
    robot__<kind>__poses__<side>::yam__xyz         (T, 3)  grasp site position, the arm's base
    robot__<kind>__poses__<side>::yam__rot_6d      (T, 6)  first two rows of its rotation
    robot__<kind>__grippers__<side>::yam_hand      (T, 1)
    robot__<kind>__poses__<side>::yam__xyz_relative     (T, 3)  } the pose in the frame of the
    robot__<kind>__poses__<side>::yam__rot_6d_relative  (T, 6)  } anchor's *measured* pose

with `<kind>` `actual` (FK of the measured joints: lowdim.npz `actual_poses`) and `action`
(FK of the commanded joints: `action`), both as kinematics writes them (docs/kinematics.md).
An episode converted before kinematics existed has no poses: its samples carry the joints
only, as upstream's do when a frame lacks `action`. Upstream builds the relative pose from
the rot_6d again (Gram-Schmidt); here it comes from the full rotation, the same to float
precision. All float32, as upstream stores them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout
from raiden_platform.datasets.processed import ProcessedEpisode
from raiden_platform.kinematics.poses import POSE_VECTOR_DIMS, invert, poses_from_vectors

ROBOT = "yam"
JOINTS_PER_ARM = 7


def follower_sides(episode: ProcessedEpisode) -> list[str]:
    """Each follower's side, in the order of the joint columns (and of the pose blocks)."""
    columns = episode.metadata.get("joint_columns", [])
    followers = list(dict.fromkeys(str(c).rpartition(":")[0] for c in columns))
    kinematics = episode.metadata.get("kinematics") or {}
    sides = [str((kinematics.get(f) or {}).get("side", "")) for f in followers]
    if sides and all(sides):
        return sides
    # Converted before `kinematics` was recorded: conversion orders followers left first.
    arms = np.asarray(episode.lowdim[layout.JOINTS_KEY]).shape[1] // JOINTS_PER_ARM
    return ["left", "right"][:arms] if arms <= 2 else [f"arm{i}" for i in range(arms)]


def rot_6d(rotations: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(..., 3, 3) -> (..., 6): the first two rows, row-major (upstream's and vla_foundry's)."""
    return rotations[..., :2, :].reshape(*rotations.shape[:-2], 6)


def window_arrays(
    episode: ProcessedEpisode, steps: npt.NDArray[np.int64], anchor_step: int
) -> dict[str, npt.NDArray[Any]]:
    """The joint and pose arrays of the window `steps` (frame numbers); `anchor_step` is the
    anchor's position in the window (the reference of the relative poses)."""
    out: dict[str, npt.NDArray[Any]] = {}
    joints = np.asarray(episode.lowdim[layout.JOINTS_KEY])[steps]
    commanded = np.asarray(episode.lowdim[layout.JOINTS_CMD_KEY])[steps]
    sides = follower_sides(episode)
    for i, side in enumerate(sides):
        columns = slice(JOINTS_PER_ARM * i, JOINTS_PER_ARM * (i + 1))
        out[f"robot__actual__joint_position__{side}::{ROBOT}"] = joints[:, columns]
        out[f"robot__desired__joint_position__{side}::{ROBOT}"] = commanded[:, columns]
    actual = episode.lowdim.get(layout.ACTUAL_POSES_KEY)
    action = episode.lowdim.get(layout.ACTION_KEY)
    if actual is None or action is None or actual.shape[1] != POSE_VECTOR_DIMS * len(sides):
        return {k: v.astype(np.float32) for k, v in out.items()}
    for i, side in enumerate(sides):
        block = slice(POSE_VECTOR_DIMS * i, POSE_VECTOR_DIMS * (i + 1))
        measured, _ = poses_from_vectors(np.asarray(actual, np.float64)[steps, block])
        reference = invert(measured[anchor_step])
        for kind, vectors in (("actual", actual), ("action", action)):
            poses, grip = poses_from_vectors(np.asarray(vectors, np.float64)[steps, block])
            relative = reference @ poses
            name = f"robot__{kind}__poses__{side}::{ROBOT}"
            out[f"{name}__xyz"] = poses[:, :3, 3]
            out[f"{name}__rot_6d"] = rot_6d(poses[:, :3, :3])
            out[f"robot__{kind}__grippers__{side}::{ROBOT}_hand"] = grip[:, None]
            out[f"{name}__xyz_relative"] = relative[:, :3, 3]
            out[f"{name}__rot_6d_relative"] = rot_6d(relative[:, :3, :3])
    return {k: v.astype(np.float32) for k, v in out.items()}


def future_motion_m(
    episode: ProcessedEpisode, anchor: int, future: npt.NDArray[np.int64]
) -> float | None:
    """How far the grasp sites move after the anchor: the largest distance (m), over every
    follower and every frame of `future`, of its measured position from the anchor's (None
    for an episode without poses). A window is "still" when this is under a threshold: both
    arms stay within it (our reading of upstream's --filter-still-samples)."""
    actual = episode.lowdim.get(layout.ACTUAL_POSES_KEY)
    sides = follower_sides(episode)
    if actual is None or actual.shape[1] != POSE_VECTOR_DIMS * len(sides):
        return None
    vectors = np.asarray(actual, np.float64)
    worst = 0.0
    for i in range(len(sides)):
        xyz = vectors[:, POSE_VECTOR_DIMS * i : POSE_VECTOR_DIMS * i + 3]
        if len(future):
            worst = max(worst, float(np.linalg.norm(xyz[future] - xyz[anchor], axis=1).max()))
    return worst
