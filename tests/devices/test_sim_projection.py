"""The geometric scene draws what its camera's true pose says: the board's corners where a
pinhole projection puts them, the table's depth where the ray meets the plane, and the room's
walls beyond it."""

from __future__ import annotations

import numpy as np
import pytest

from raiden_platform.calibration.detection import BoardDetector
from raiden_platform.devices.sim.projection import WALL_RGB, GeometricScene, focal_px
from raiden_platform.devices.sim.world import (
    ROOM_PLANES,
    RigGeometry,
    SimWorld,
    invert,
    look_at,
)

SIZE = (320, 240)


def _k() -> np.ndarray:
    f = focal_px(SIZE[0], 56.0)
    return np.array([[f, 0, SIZE[0] / 2], [0, f, SIZE[1] / 2], [0, 0, 1.0]])


@pytest.mark.parametrize("static", [False, True])
def test_board_corners_land_where_the_pose_projects_them(static: bool) -> None:
    world = SimWorld(seed=3)
    pose = look_at((0.22, 0.04, 0.36), (0.40, 0.0, 0.0))
    scene = GeometricScene(RigGeometry(world, {}), _k(), SIZE, lambda _: pose, static=static,
                           sensor_noise=True)  # fmt: skip
    colour, _ = scene.render(np.zeros(14))
    detector = BoardDetector(world.board, _k())
    view = detector.detect(colour)
    assert view is not None and view.corner_count >= 30
    truth = invert(pose) @ world.world_from_board()
    errors = np.linalg.norm(detector.project(view.ids, truth) - view.pixels, axis=1)
    assert np.percentile(errors, 99) < 1.0


def test_table_depth_is_the_ray_plane_distance() -> None:
    world = SimWorld()
    pose = look_at((0.0, 0.0, 0.5), (1.5, 0.0, 0.2))
    scene = GeometricScene(RigGeometry(world, {}), _k(), SIZE, lambda _: pose, static=False)
    _, depth = scene.render(np.zeros(14))
    k = _k()
    for u, v in ((10, 230), (160, 200), (300, 150)):
        ray = np.linalg.solve(k, [u, v, 1.0])
        world_ray = pose[:3, :3] @ ray  # z along the optical axis is 1
        z = -pose[2, 3] / world_ray[2]  # metres along the optical axis to z = 0
        assert abs(int(depth[v, u]) - z * 1000) <= 1
    # Above the horizon: the first of the room's walls and ceiling the ray meets.
    for u, v in ((160, 10), (10, 40), (310, 10)):
        world_ray = pose[:3, :3] @ np.linalg.solve(k, [u, v, 1.0])
        hits = [(offset - np.dot(normal, pose[:3, 3])) / np.dot(normal, world_ray)
                for normal, offset in ROOM_PLANES if np.dot(normal, world_ray) < 0]  # fmt: skip
        assert abs(int(depth[v, u]) - min(hits) * 1000) <= 1


def test_a_camera_looking_up_sees_the_room() -> None:
    """A wrist camera turned away from the table still gets depth, as in a real lab."""
    pose = look_at((0.3, 0.3, 0.4), (0.3, 1.0, 1.5))
    scene = GeometricScene(RigGeometry(SimWorld(), {}), _k(), SIZE, lambda _: pose, static=False)
    colour, depth = scene.render(np.zeros(14))
    assert np.all(depth > 0)
    assert np.all(colour == WALL_RGB)  # no table in view


def test_a_wrist_camera_follows_its_pose() -> None:
    world = SimWorld()
    poses = [look_at((0.25, 0.0, 0.35), (0.40, 0.0, 0.0)), look_at((1.2, 0.5, 0.3), (2, 1, 0.4))]
    current = [poses[0]]
    scene = GeometricScene(RigGeometry(world, {}), _k(), SIZE, lambda _: current[0], static=False)
    detector = BoardDetector(world.board, _k())
    assert detector.detect(scene.render(np.zeros(14))[0]) is not None
    current[0] = poses[1]
    assert detector.detect(scene.render(np.zeros(14))[0]) is None
