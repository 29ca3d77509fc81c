"""Board views rendered by the simulator's geometric scene at camera poses chosen directly (no
arm model needed): wrist cameras above the board at varied angles, one scene camera, and the
grasp poses those camera poses imply through the simulator's true mounts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from raiden_platform.calibration.detection import BoardDetector
from raiden_platform.calibration.solve import PoseObservation
from raiden_platform.devices.sim.projection import GeometricScene, focal_px
from raiden_platform.devices.sim.world import RigGeometry, SimWorld, invert, look_at, transform

SIZE = (320, 240)  # the wrist cameras' frames: small, so the test is quick
SCENE_SIZE = (640, 480)  # the scene camera is 0.9 m from the board
#: Stands in for an arm model's flange -> grasp site (the YAM's is 13.5 cm along the tool).
FLANGE_FROM_GRASP = transform((0.0, 0.0, -np.pi / 2), (0.0, 0.0, 0.1347))
ROLES = {"scene": "scene", "left_wrist": "left_wrist", "right_wrist": "right_wrist"}


@dataclass
class SyntheticRig:
    world: SimWorld
    camera_matrix: npt.NDArray[np.float64]
    observations: list[PoseObservation]
    detectors: dict[str, BoardDetector]

    def true_grasp_from_camera(self, side: str) -> npt.NDArray[np.float64]:
        return invert(FLANGE_FROM_GRASP) @ self.world.flange_from_wrist_camera(side)

    def true_left_base_from_scene(self) -> npt.NDArray[np.float64]:
        return invert(self.world.world_from_base("left")) @ self.world.world_from_scene_camera(
            "scene"
        )


def _geometry(world: SimWorld) -> RigGeometry:
    return RigGeometry(world, {})


def make_rig(poses: int = 15, seed: int = 7, hide_board_from: str | None = None) -> SyntheticRig:
    world = SimWorld(seed=seed)
    geometry = _geometry(world)
    f = focal_px(SIZE[0], 56.0)
    k = np.array([[f, 0, SIZE[0] / 2], [0, f, SIZE[1] / 2], [0, 0, 1.0]])
    board = world.world_from_board()
    centre = board[:3, 3] + board[:3, :3] @ np.array([world.board.width_m / 2,
                                                      world.board.height_m / 2, 0])  # fmt: skip
    rng = np.random.default_rng(seed)
    scene_pose = world.world_from_scene_camera("scene")
    scene_k = np.diag([2.0, 2.0, 1.0]) @ k
    scene = GeometricScene(geometry, scene_k, SCENE_SIZE, lambda _: scene_pose, static=True,
                           sensor_noise=True, seed=seed)  # fmt: skip
    detectors = {name: BoardDetector(world.board, k) for name in ROLES}
    detectors["scene"] = BoardDetector(world.board, scene_k)
    current: dict[str, npt.NDArray[np.float64]] = {}
    wrists = {
        side: GeometricScene(
            geometry,
            k,
            SIZE,
            lambda _, s=side: current[s],
            static=False,
            sensor_noise=True,
            seed=seed + i,
        )
        for i, side in enumerate(("left", "right"))
    }
    observations = []
    for index in range(poses):
        grasps, views = {}, {}
        for side in ("left", "right"):
            name = f"{side}_wrist"
            eye = centre + np.array([rng.uniform(-0.22, 0.02), rng.uniform(-0.15, 0.15),
                                     rng.uniform(0.28, 0.42)])  # fmt: skip
            roll = transform((0.0, 0.0, rng.uniform(-0.7, 0.7)), (0.0, 0.0, 0.0))
            camera = look_at(eye, centre + rng.normal(0.0, 0.03, 3)) @ roll
            if name == hide_board_from:
                camera = look_at(eye, eye + np.array([1.0, 0.0, 0.3]))  # looking away
            base = world.world_from_base(side)
            flange = camera @ invert(world.flange_from_wrist_camera(side))
            grasps[side] = invert(base) @ flange @ FLANGE_FROM_GRASP
            current[side] = camera
            views[name] = detectors[name].detect(wrists[side].render(np.zeros(14))[0])
        views["scene"] = detectors["scene"].detect(scene.render(np.zeros(14))[0])
        observations.append(PoseObservation(f"pose_{index}", grasps, views))
    return SyntheticRig(world, k, observations, detectors)
