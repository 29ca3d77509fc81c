"""Calibration against the simulator's truth: hand-eye, the scene camera's pose, left<->right
bases. Bounds are loose (the benchmark reports the measured figures)."""

from __future__ import annotations

import pytest

from raiden_platform.calibration.solve import solve_rig
from raiden_platform.calibration.transforms import rotation_deg, translation_mm
from tests.calibration.synthetic_rig import ROLES, SyntheticRig, make_rig


@pytest.fixture(scope="module")
def rig() -> SyntheticRig:
    return make_rig(poses=12)


def test_every_camera_is_calibrated_close_to_the_truth(rig: SyntheticRig) -> None:
    result = solve_rig(ROLES, rig.detectors, rig.observations)
    assert result.ok, {n: c.verdict for n, c in result.cameras.items()}
    for side in ("left", "right"):
        camera = result.cameras[f"{side}_wrist"]
        assert camera.transform is not None and camera.method is not None
        truth = rig.true_grasp_from_camera(side)
        assert translation_mm(camera.transform, truth) < 4.0
        assert rotation_deg(camera.transform, truth) < 0.4
    scene = result.cameras["scene"]
    assert scene.transform is not None and scene.reference_frame == "left_arm_base"
    assert translation_mm(scene.transform, rig.true_left_base_from_scene()) < 6.0
    assert rotation_deg(scene.transform, rig.true_left_base_from_scene()) < 0.6
    assert result.left_base_from_right_base is not None
    truth = rig.world.left_base_from_right_base()
    assert translation_mm(result.left_base_from_right_base, truth) < 6.0
    assert rotation_deg(result.left_base_from_right_base, truth) < 0.6


def test_the_mount_is_not_the_nominal_one(rig: SyntheticRig) -> None:
    """The truth differs from the design by millimetres: a solver that returned the nominal
    mount would fail the test above."""
    nominal, true = (rig.world.nominal_flange_from_wrist_camera("left"),
                     rig.world.flange_from_wrist_camera("left"))  # fmt: skip
    assert translation_mm(nominal, true) > 1.0 or rotation_deg(nominal, true) > 1.0


def test_methods_are_compared_and_the_best_is_kept(rig: SyntheticRig) -> None:
    camera = solve_rig(ROLES, rig.detectors, rig.observations).cameras["left_wrist"]
    assert len(camera.method_rms_px) >= 3
    assert camera.method == min(camera.method_rms_px, key=camera.method_rms_px.__getitem__)
    assert camera.rms_px is not None and camera.rms_px < 1.0


def test_a_camera_that_never_sees_the_board_names_the_poses() -> None:
    rig = make_rig(poses=4, hide_board_from="right_wrist")
    result = solve_rig(ROLES, rig.detectors, rig.observations)
    right = result.cameras["right_wrist"]
    assert not result.ok and right.transform is None
    assert right.saw_board == () and len(right.missed_board) == 4
    assert "needs 3" in right.verdict
    assert result.left_base_from_right_base is None
    assert result.cameras["left_wrist"].problem is None


def test_reprojection_over_the_limit_is_not_ok(rig: SyntheticRig) -> None:
    result = solve_rig(ROLES, rig.detectors, rig.observations, max_rms_px=1e-4)
    assert all("reprojection error" in c.verdict for c in result.cameras.values())


def test_a_wrong_gripper_pose_is_rejected(rig: SyntheticRig) -> None:
    bad = rig.observations[3]
    shifted = {**bad.base_from_grasp}
    shifted["left"] = shifted["left"].copy()
    shifted["left"][:3, 3] += (0.03, -0.02, 0.02)
    observations = list(rig.observations)
    observations[3] = type(bad)(bad.name, shifted, bad.views)
    camera = solve_rig(ROLES, rig.detectors, observations).cameras["left_wrist"]
    assert camera.rejected == (bad.name,)
    assert bad.name not in camera.used
    assert translation_mm(camera.transform, rig.true_grasp_from_camera("left")) < 4.0  # type: ignore[arg-type]
