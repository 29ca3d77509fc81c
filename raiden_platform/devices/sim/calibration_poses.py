"""Calibration poses for the simulated rig, as an operator would record them on a real one:
follower joint positions where each wrist camera sees the whole board from a different angle.

Found around one pose reached by inverse kinematics through the *nominal* mount (the camera
looking down at the board), as an operator aims by eye: the true mount, a few millimetres
off, is what calibration then finds.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.sim.world import RigGeometry, Transform, invert

IK_ITERATIONS = 60
SEED_SAMPLES = 4000
MAX_BATCHES = 200
SEED_ROUNDS = 25
VIEW_DISTANCE_M = 0.38
#: How far poses spread around the seed, per joint (rad): 0.2 turns the camera 10-20 deg.
JOINT_SPREAD_RAD = 0.2
IK_TOLERANCE = 1e-5
GRIPPER_OPEN_RAD = 0.0


def _error(target: Transform, pose: Transform) -> npt.NDArray[np.float64]:
    """6-vector: translation difference and the rotation vector from pose to target."""
    rotation = target[:3, :3] @ pose[:3, :3].T
    angle = np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1.0, 1.0))
    axis = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
                     rotation[1, 0] - rotation[0, 1]])  # fmt: skip
    rvec = axis * (0.5 * angle / np.sin(angle)) if angle > 1e-9 else 0.5 * axis
    return np.concatenate([target[:3, 3] - pose[:3, 3], rvec])


def solve_ik(geometry: RigGeometry, side: str, base_from_flange: Transform,
             start: npt.NDArray[np.float64]) -> npt.NDArray[np.float64] | None:  # fmt: skip
    """Joints (6) putting the flange at `base_from_flange`, within the model's joint ranges,
    or None. Damped least squares on a numerical Jacobian."""
    arm = geometry.arms[side]
    ranges = np.asarray(arm.joint_ranges, dtype=np.float64)
    q = np.clip(np.asarray(start, dtype=np.float64), ranges[:, 0], ranges[:, 1])
    for _ in range(IK_ITERATIONS):
        # q and its six nudged copies in one batched FK call.
        batch = np.vstack([q, q + 1e-6 * np.eye(6)])
        poses = arm.body_poses(batch, arm.flange_body)
        error = _error(base_from_flange, poses[0])
        if np.linalg.norm(error) < IK_TOLERANCE:
            return q
        jacobian = np.column_stack(
            [(error - _error(base_from_flange, p)) / 1e-6 for p in poses[1:]]
        )
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + 1e-4 * np.eye(6), error)
        q = np.clip(q + step, ranges[:, 0], ranges[:, 1])
    return None


def _sees_board(geometry: RigGeometry, side: str, base_from_flange: Transform) -> bool:
    """Most of the board in the nominal camera's view (56 deg, 4:3), 0.2-0.6 m away: its
    centre in the middle half of the image and at least three of its corners in the image."""
    world = geometry.world
    camera = (world.world_from_base(side) @ base_from_flange
              @ world.nominal_flange_from_wrist_camera(side))  # fmt: skip
    board = world.world_from_board()
    w, h = world.board.width_m, world.board.height_m
    points = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1],
                       [w / 2, h / 2, 0, 1]], float)  # fmt: skip
    local = (invert(camera) @ board @ points.T).T[:, :3]
    if np.any(local[:, 2] < 0.2) or np.any(local[:, 2] > 0.6):
        return False
    tan_x, tan_y = np.tan(np.radians(28.0)), np.tan(np.radians(28.0)) * 0.75
    x, y = local[:, 0] / local[:, 2] / tan_x, local[:, 1] / local[:, 2] / tan_y
    inside = (np.abs(x[:4]) < 0.95) & (np.abs(y[:4]) < 0.95)
    return bool(abs(x[4]) < 0.5 and abs(y[4]) < 0.5 and inside.sum() >= 3)


def _aim_cost(
    geometry: RigGeometry, side: str, flanges: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """How far each flange pose (N x 4 x 4) is from aiming the nominal camera at the board's
    centre from VIEW_DISTANCE_M: the angle off (rad) plus the distance off (m, x3)."""
    world = geometry.world
    board = world.world_from_board()
    centre = board[:3, :3] @ np.array([world.board.width_m / 2, world.board.height_m / 2, 0])
    centre = centre + board[:3, 3]
    cameras = world.world_from_base(side) @ flanges @ world.nominal_flange_from_wrist_camera(side)
    to_centre = centre - cameras[:, :3, 3]
    distance = np.linalg.norm(to_centre, axis=1)
    cos = np.einsum("ij,ij->i", cameras[:, :3, 2], to_centre) / distance
    # Looking down at the board, not along it: the optical axis near the table's normal.
    steep = np.arccos(np.clip(-cameras[:, 2, 2], -1, 1))
    off_axis = np.arccos(np.clip(cos, -1, 1))
    cost: npt.NDArray[np.float64] = (off_axis + 3 * abs(distance - VIEW_DISTANCE_M)
                                     + 0.5 * np.maximum(steep - np.radians(25.0), 0))  # fmt: skip
    return cost


def _seed_joints(
    geometry: RigGeometry, side: str, rng: np.random.Generator
) -> npt.NDArray[np.float64]:
    """Joints whose camera looks at the board's centre: the best of a random batch, then a
    local search around it (batched FK; no IK needed)."""
    arm = geometry.arms[side]
    ranges = np.asarray(arm.joint_ranges)
    batch = rng.uniform(ranges[:, 0], ranges[:, 1], (SEED_SAMPLES, 6))
    best = batch[int(np.argmin(_aim_cost(geometry, side, arm.body_poses(batch, arm.flange_body))))]
    for sigma in np.geomspace(0.3, 0.01, SEED_ROUNDS):
        batch = np.clip(best + rng.normal(0.0, sigma, (64, 6)), ranges[:, 0], ranges[:, 1])
        batch[0] = best
        costs = _aim_cost(geometry, side, arm.body_poses(batch, arm.flange_body))
        best = batch[int(np.argmin(costs))]
    seed: npt.NDArray[np.float64] = best
    return seed


def board_views(geometry: RigGeometry, count: int, seed: int = 0) -> list[dict[str, list[float]]]:
    """`count` poses, each {"follower_l": 7 values, "follower_r": 7 values} (6 joints and the
    gripper), as upstream's calibration_poses.json holds them: joints around one where the
    camera looks down at the board, kept when the whole board stays in view."""
    rng = np.random.default_rng(seed)
    chosen: dict[str, list[list[float]]] = {}
    for side in ("left", "right"):
        arm = geometry.arms[side]
        ranges = np.asarray(arm.joint_ranges)
        centre = _seed_joints(geometry, side, rng)
        kept: list[list[float]] = []
        for _ in range(MAX_BATCHES):
            if len(kept) >= count:
                break
            batch = np.clip(centre + rng.normal(0.0, JOINT_SPREAD_RAD, (64, 6)),
                            ranges[:, 0], ranges[:, 1])  # fmt: skip
            flanges = arm.body_poses(batch, arm.flange_body)
            for q, flange in zip(batch, flanges, strict=True):
                if len(kept) < count and _sees_board(geometry, side, flange):
                    kept.append([*map(float, q), GRIPPER_OPEN_RAD])
        if len(kept) < count:
            raise RuntimeError(f"found {len(kept)} of {count} poses where the {side} wrist "
                               "camera sees the board")  # fmt: skip
        chosen[side] = kept
    return [{"follower_l": left, "follower_r": right}
            for left, right in zip(chosen["left"], chosen["right"], strict=True)]  # fmt: skip
