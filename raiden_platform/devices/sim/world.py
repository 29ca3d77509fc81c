"""The simulated rig's true geometry: a table, a ChArUco board lying on it, the two arms' bases,
the scene cameras fixed in the world and the wrist cameras on the followers' flanges.

World frame: origin on the table top, x forward (away from the arms), y to the left, z up;
metres. A transform `T_a_b` maps coordinates in frame b to frame a (the pose of b in a).
Camera frames are OpenCV's (x right, y down, z along the optical axis).

The wrist mounts are a few millimetres and degrees off their nominal design, drawn from the
seed: the true values are known to the simulator and to the tests that check calibration
against them, never to calibration itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.charuco import DEFAULT_BOARD, BoardSpec
from raiden_platform.kinematics.poses import invert as invert  # the one rigid inverse

Transform = npt.NDArray[np.float64]  # 4 x 4
SIDES = ("left", "right")
#: The links drawn for each arm, base to tip (names in the YAM MuJoCo models); link_1 and
#: link_5 sit within a few cm of their neighbours, and every body costs a FK call per frame.
ARM_BODIES = ("link_2", "link_3", "link_4", "link_6")
MOUNT_TRANSLATION_SIGMA_M = 0.003
MOUNT_ROTATION_SIGMA_DEG = 2.0
#: The room around the rig, as planes n . x = d (n pointing into the room): walls behind the
#: arms, in front of the table and to either side, and a ceiling. A real lab has walls within
#: a depth camera's range, so a wrist camera that looks up or away still gets depth.
ROOM_PLANES = (
    ((1.0, 0.0, 0.0), -1.2),
    ((-1.0, 0.0, 0.0), -2.2),
    ((0.0, -1.0, 0.0), -1.8),
    ((0.0, 1.0, 0.0), -1.8),
    ((0.0, 0.0, -1.0), -2.3),
)


class ArmModel(Protocol):
    """What the simulator needs of an arm's forward kinematics (kinematics.ArmKinematics)."""

    flange_body: str
    joint_ranges: npt.NDArray[np.float64]  # (6, 2) lower, upper (rad)

    def body_poses(self, q: npt.NDArray[np.float64], body: str) -> npt.NDArray[np.float64]: ...

    def grasp_poses(self, q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...


def transform(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> Transform:
    """A 4x4 transform from a 3x3 rotation (or a rotation vector) and a translation."""
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3):
        rot = np.asarray(cv2.Rodrigues(rot.reshape(3, 1))[0], dtype=np.float64)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, np.asarray(translation, dtype=np.float64)
    return out


def look_at(eye: npt.ArrayLike, target: npt.ArrayLike, up: npt.ArrayLike = (0, 0, 1)) -> Transform:
    """T_world_camera of an OpenCV camera at `eye` looking at `target`, `up` roughly up."""
    eye_v, target_v = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    forward = target_v - eye_v
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return transform(np.column_stack([right, down, forward]), eye_v)


@dataclass(frozen=True, slots=True)
class SimWorld:
    """The rig's layout, fixed by `seed`."""

    seed: int = 0
    board: BoardSpec = DEFAULT_BOARD

    def _rng(self, *salt: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, *salt])

    def world_from_board(self) -> Transform:
        """The board lies face up on the table, 0.38 m in front of the arms, turned 4 deg."""
        yaw = np.radians(4.0)
        # Board x runs to the right of someone facing +x (world -y), y towards the arms.
        rotation = np.array([[-np.sin(yaw), -np.cos(yaw), 0.0],
                             [-np.cos(yaw), np.sin(yaw), 0.0],
                             [0.0, 0.0, -1.0]])  # fmt: skip
        centre = np.array([0.38, 0.0, 0.0])
        half = np.array([self.board.width_m / 2, self.board.height_m / 2, 0.0])
        return transform(rotation, centre - rotation @ half)

    def world_from_base(self, side: str) -> Transform:
        """Each arm's base: 0.3 m either side of the centre line, facing +x; the right one is
        a little off square (1.5 deg, 12 mm forward, 4 mm high), as real rigs are."""
        if side == "left":
            return transform(np.zeros(3), (0.0, 0.30, 0.0))
        return transform((0.0, 0.0, np.radians(-1.5)), (0.012, -0.30, 0.004))

    def left_base_from_right_base(self) -> Transform:
        return invert(self.world_from_base("left")) @ self.world_from_base("right")

    def world_from_scene_camera(self, name: str, index: int = 0) -> Transform:
        """A scene camera in front of the table looking back at the arms and the board;
        further scene cameras stand further round. A few cm of seeded placement error."""
        rng = self._rng(17, index)
        angle = np.radians(25.0 * index)
        eye = np.array([0.95 * np.cos(angle), 0.95 * np.sin(angle), 0.62])
        target = np.array([0.28, 0.0, 0.02]) + rng.normal(0.0, 0.02, 3)
        return look_at(eye + rng.normal(0.0, 0.02, 3), target)

    def nominal_flange_from_wrist_camera(self, side: str, upside_down: bool = False) -> Transform:
        """The wrist camera's mount as designed: 6.5 cm off the tool axis, 2 cm along it,
        looking along the tool and tilted 15 deg towards it; `upside_down` turns it 180 deg
        about its optical axis (its raw images are upside down)."""
        tilt = np.radians(15.0)
        rotation = cv2.Rodrigues(np.array([[-tilt], [0.0], [0.0]]))[0]
        mount = transform(rotation, (0.0, -0.065, 0.02))
        return mount @ transform((0.0, 0.0, np.pi), np.zeros(3)) if upside_down else mount

    def flange_from_wrist_camera(self, side: str, upside_down: bool = False) -> Transform:
        """The true mount: the nominal one off by a few mm and degrees (seeded)."""
        rng = self._rng(29, SIDES.index(side))
        offset = rng.normal(0.0, MOUNT_TRANSLATION_SIGMA_M, 3)
        turn = np.radians(rng.normal(0.0, MOUNT_ROTATION_SIGMA_DEG, 3))
        nominal = self.nominal_flange_from_wrist_camera(side, upside_down)
        return nominal @ transform(turn, offset)


class RigGeometry:
    """The world plus each arm's forward kinematics: where everything is for given joints."""

    def __init__(self, world: SimWorld, arms: dict[str, ArmModel]) -> None:
        self.world = world
        self.arms = arms
        self._grasp_from_flange = {
            side: invert(arm.grasp_poses(np.zeros((1, 6)))[0])
            @ arm.body_poses(np.zeros((1, 6)), arm.flange_body)[0]
            for side, arm in arms.items()
        }

    def base_from_flange(self, side: str, q: npt.NDArray[np.float64]) -> Transform:
        arm = self.arms[side]
        pose: Transform = arm.body_poses(np.asarray(q, dtype=np.float64).reshape(1, 6),
                                         arm.flange_body)[0]  # fmt: skip
        return pose

    def world_from_wrist_camera(self, side: str, q: npt.NDArray[np.float64],
                                upside_down: bool = False) -> Transform:  # fmt: skip
        mount = self.world.flange_from_wrist_camera(side, upside_down)
        pose: Transform = self.world.world_from_base(side) @ self.base_from_flange(side, q) @ mount
        return pose

    def grasp_from_wrist_camera(self, side: str, upside_down: bool = False) -> Transform:
        """The hand-eye transform calibration estimates (camera -> grasp site), true value."""
        mount = self.world.flange_from_wrist_camera(side, upside_down)
        pose: Transform = self._grasp_from_flange[side] @ mount
        return pose

    def arm_points(
        self, joints: dict[str, npt.NDArray[np.float64]]
    ) -> dict[str, npt.NDArray[np.float64]]:
        """Each arm's base, link origins and grasp site in the world (P x 3), for its six
        joints. Arms sharing one model share its FK calls (one batch per body)."""
        sides = [s for s in SIDES if s in joints and s in self.arms]
        out: dict[str, npt.NDArray[np.float64]] = {}
        by_model: dict[int, list[str]] = {}
        for side in sides:
            by_model.setdefault(id(self.arms[side]), []).append(side)
        for group in by_model.values():
            arm = self.arms[group[0]]
            q = np.array([np.asarray(joints[s], dtype=np.float64).reshape(6) for s in group])
            bodies = np.stack([arm.body_poses(q, body) for body in ARM_BODIES], axis=1)
            for i, side in enumerate(group):
                flange_from_grasp = invert(self._grasp_from_flange[side])
                grasp = bodies[i, -1] @ flange_from_grasp
                local = np.vstack([np.zeros(3), bodies[i, :, :3, 3], grasp[:3, 3]])
                base = self.world.world_from_base(side)
                out[side] = (base[:3, :3] @ local.T).T + base[:3, 3]
        return out
