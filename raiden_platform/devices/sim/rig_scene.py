"""The geometric scene for one simulated camera of the rig: where it is (a scene camera fixed
in the world, a wrist camera on its follower's flange) and the arms' forward kinematics.

The arms' model is the YAM follower upstream uses (kinematics.ArmKinematics, MuJoCo), loaded
once per process; only the simulator's cameras need it, so it is imported when one is made.
"""

from __future__ import annotations

import functools
import zlib

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.sim.projection import GeometricScene
from raiden_platform.devices.sim.scene import JOINTS_PER_ARM
from raiden_platform.devices.sim.world import SIDES, RigGeometry, SimWorld, Transform
from raiden_platform.optics import Intrinsics

WRIST_SIDES = {"left_wrist": "left", "right_wrist": "right"}
FOLLOWER_MODEL = "yam_4310_linear"


@functools.cache
def rig_geometry(world_seed: int) -> RigGeometry:
    from raiden_platform.kinematics.model import ArmKinematics

    arm = ArmKinematics.from_model(FOLLOWER_MODEL)
    return RigGeometry(SimWorld(seed=world_seed), {side: arm for side in SIDES})


def scene_camera_index(name: str) -> int:
    """Which of the world's scene-camera places a scene camera takes (stable per name)."""
    return 0 if name == "scene" else 1 + zlib.crc32(name.encode()) % 6


def make_geometric_scene(
    intrinsics: Intrinsics,
    *,
    name: str,
    role: str,
    upside_down: bool = False,
    world_seed: int = 0,
    seed: int = 0,
    sensor_noise: bool = False,
) -> GeometricScene:
    geometry = rig_geometry(world_seed)
    k = np.array(intrinsics.matrix, dtype=np.float64)
    side = WRIST_SIDES.get(role)
    if side is None:
        fixed = geometry.world.world_from_scene_camera(name, scene_camera_index(name))
        if upside_down:
            fixed = fixed @ np.diag([-1.0, -1.0, 1.0, 1.0])

        def pose(joints: npt.NDArray[np.float64]) -> Transform:
            return fixed
    else:
        offset = SIDES.index(side) * JOINTS_PER_ARM

        def pose(joints: npt.NDArray[np.float64]) -> Transform:
            return geometry.world_from_wrist_camera(side, joints[offset : offset + 6], upside_down)

    return GeometricScene(geometry, k, (intrinsics.width, intrinsics.height), pose,
                          static=side is None, seed=seed, sensor_noise=sensor_noise,
                          hidden_arm=side)  # fmt: skip
