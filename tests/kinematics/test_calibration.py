"""The calibration file: upstream's calibration_results.json read and written both ways, its
right_base_to_left_base direction trap, and bad files refused with one line."""

from __future__ import annotations

import copy
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from raiden_platform.errors import CalibrationFileError
from raiden_platform.kinematics.calibration import (
    CameraCalibration,
    CameraKind,
    RigCalibration,
    calibration_json,
    parse_calibration,
    read_calibration,
    rotation_vector,
    write_calibration,
)
from tests.fixtures.calibration_files import rigid

#: The right arm's base 0.62 m along the left base's x, turned (172 deg about z) to face it.
LEFT_FROM_RIGHT = rigid([0, 0, 3.0], [0.62, 0.03, 0.01])
WRIST = rigid([0.1, -0.2, 1.5], [0.03, -0.01, -0.06])
SCENE = rigid([2.0, 0.3, -0.2], [0.3, 0.7, 0.55])


def _upstream_file() -> dict[str, Any]:
    """What upstream's `rd calibrate` writes (upstream-spec §7.3), both wrists and a scene."""

    def block(t: NDArray[np.float64], **more: Any) -> dict[str, Any]:
        return {
            "success": True,
            "rotation_matrix": t[:3, :3].tolist(),
            "translation_vector": t[:3, 3].tolist(),
            "rotation_vector": cv2.Rodrigues(t[:3, :3])[0].ravel().tolist(),
            **more,
        }

    intrinsics = {"camera_matrix": [[600, 0, 320], [0, 600, 240], [0, 0, 1]],
                  "distortion_coeffs": [0, 0, 0, 0, 0], "image_size": [640, 480],
                  "source": "realsense_sdk_factory_calibration"}  # fmt: skip
    wrist = {"type": "hand_eye", "serial_number": "218622271234", "intrinsics": intrinsics,
             "num_poses_used": 14,
             "hand_eye_calibration": block(WRIST, method="CALIB_HAND_EYE_TSAI")}  # fmt: skip
    return {
        "version": "1.0",
        "timestamp": "2026-12-01T10:20:30.123456",
        "coordinate_frame": "left_arm_base",
        "charuco_config": {
            "squares_x": 9,
            "squares_y": 6,
            "square_length": 0.03,
            "marker_length": 0.022,
            "dictionary": "DICT_5X5_100",
        },
        "cameras": {
            "left_wrist_camera": wrist,
            "right_wrist_camera": {**copy.deepcopy(wrist), "serial_number": "218622275678"},
            "scene_camera": {
                "type": "scene",
                "serial_number": "38105210",
                "num_poses_used": 15,
                "extrinsics": block(SCENE, reference_frame="left_arm_base"),
            },
        },
        "quality_metrics": {
            "overall_success": True,
            "poses_collected": 15,
            "poses_with_detections": 15,
            "detection_rate": 1.0,
        },
        "bimanual_transform": {
            # As upstream stores it: despite the name, left-base -> right-base coordinates.
            "right_base_to_left_base": np.linalg.inv(LEFT_FROM_RIGHT).tolist(),
            "computed_from_calibration": True,
            "description": "Transform from right arm base to left arm base",
        },
    }


def test_right_base_to_left_base_holds_left_to_right_the_upstream_direction_trap() -> None:
    data = _upstream_file()
    calibration = parse_calibration(data)
    assert calibration.T_left_from_right is not None
    # The right base's origin is 0.62 m along the left base's x axis.
    origin = calibration.T_left_from_right @ [0, 0, 0, 1]
    assert np.allclose(origin[:3], [0.62, 0.03, 0.01])
    stored = np.array(data["bimanual_transform"]["right_base_to_left_base"])
    assert not np.allclose(stored, calibration.T_left_from_right)  # the name is a lie...
    assert np.allclose(stored @ [0.62, 0.03, 0.01, 1], [0, 0, 0, 1])  # ...it maps left -> right
    written = calibration_json(calibration)["bimanual_transform"]["right_base_to_left_base"]
    assert np.allclose(written, stored)  # and we write it the way upstream reads it


def test_an_upstream_file_reads_into_the_model_and_back() -> None:
    data = _upstream_file()
    calibration = parse_calibration(data)
    left, right, scene = (calibration.cameras[n] for n in
                          ("left_wrist_camera", "right_wrist_camera", "scene_camera"))  # fmt: skip
    assert (left.kind, left.arm, right.arm) == (CameraKind.WRIST, "left", "right")
    assert left.transform is not None and np.allclose(left.transform, WRIST)
    assert scene.kind is CameraKind.SCENE and scene.in_left_base
    assert scene.transform is not None and np.allclose(scene.transform, SCENE)
    assert (left.poses_used, scene.poses_used, left.method) == (14, 15, "CALIB_HAND_EYE_TSAI")
    assert calibration.calibrated_at.tzinfo is not None
    again = calibration_json(calibration)
    for name, camera in data["cameras"].items():
        block = "hand_eye_calibration" if camera["type"] == "hand_eye" else "extrinsics"
        for key in ("rotation_matrix", "translation_vector", "rotation_vector"):
            assert np.allclose(again["cameras"][name][block][key], camera[block][key])
        assert again["cameras"][name]["intrinsics" if "intrinsics" in camera else "type"] == \
            camera["intrinsics" if "intrinsics" in camera else "type"]  # fmt: skip
    for key in ("version", "coordinate_frame", "charuco_config", "quality_metrics"):
        assert again[key] == data[key]
    reread = parse_calibration(json.loads(json.dumps(again)))
    assert reread.calibrated_at == calibration.calibrated_at
    assert reread.T_left_from_right is not None and calibration.T_left_from_right is not None
    assert np.allclose(reread.T_left_from_right, calibration.T_left_from_right)


def test_our_result_round_trips_through_the_file(tmp_path: Path) -> None:
    ours = RigCalibration(
        calibrated_at=datetime(2026, 12, 18, 3, 0, tzinfo=UTC),
        cameras={
            "left_wrist": CameraCalibration(
                "left_wrist",
                CameraKind.WRIST,
                WRIST,
                "grasp_site",
                arm="left",
                reprojection_error_px=0.21,
                poses_used=14,
                poses_rejected=1,
            ),
            "scene": CameraCalibration(
                "scene",
                CameraKind.SCENE,
                SCENE,
                "left_arm_base",
                reprojection_error_px=0.33,
                poses_used=15,
            ),
        },
        T_left_from_right=LEFT_FROM_RIGHT,
    )
    path = tmp_path / "calibration_results.json"
    write_calibration(path, ours)
    back = read_calibration(path, cameras=["left_wrist", "scene"])
    assert back.calibrated_at == ours.calibrated_at
    for name, camera in ours.cameras.items():
        got = back.cameras[name]
        assert got.transform is not None and camera.transform is not None
        assert np.allclose(got.transform, camera.transform, atol=1e-12)
        assert (got.kind, got.arm, got.reprojection_error_px, got.poses_used,
                got.poses_rejected) == (camera.kind, camera.arm, camera.reprojection_error_px,
                                        camera.poses_used, camera.poses_rejected)  # fmt: skip
    assert back.T_left_from_right is not None
    assert np.allclose(back.T_left_from_right, LEFT_FROM_RIGHT, atol=1e-12)


def _broken(change: str) -> dict[str, Any]:
    data = _upstream_file()
    if change == "version":
        data["version"] = "2.0"
    elif change == "rotation":
        data["cameras"]["scene_camera"]["extrinsics"]["rotation_matrix"][0] = [1.0, 0.1, 0.0]
    elif change == "nan":
        data["cameras"]["left_wrist_camera"]["hand_eye_calibration"]["translation_vector"][1] = (
            float("nan")
        )
    elif change == "bimanual":
        data["bimanual_transform"]["right_base_to_left_base"][3] = [0, 0, 1, 1]
    return data


@pytest.mark.parametrize(("change", "field", "problem"), [
    ("version", "version", "unknown format version '2.0'"),
    ("rotation", "cameras.scene_camera.extrinsics.rotation_matrix", "not a rotation"),
    ("nan", "cameras.left_wrist_camera.hand_eye_calibration.translation_vector", "not finite"),
    ("bimanual", "bimanual_transform.right_base_to_left_base", "last row"),
    ("missing", "cameras.top_camera", "missing"),
])  # fmt: skip
def test_a_bad_file_is_one_line_naming_file_and_field_and_changes_nothing(
    tmp_path: Path, change: str, field: str, problem: str
) -> None:
    path = tmp_path / "calibration_results.json"
    path.write_text(json.dumps(_broken(change)))
    before = path.read_bytes()
    with pytest.raises(CalibrationFileError) as caught:
        read_calibration(path, cameras=["scene_camera", "top_camera"])
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"calibration file {path}: {field}: ")
    assert problem in message
    assert (caught.value.path, caught.value.field) == (str(path), field)
    assert path.read_bytes() == before


def test_writing_a_bad_result_leaves_the_current_file(tmp_path: Path) -> None:
    path = tmp_path / "calibration_results.json"
    path.write_text(json.dumps(_upstream_file()))
    before = path.read_bytes()
    bad = np.eye(4)
    bad[0, 3] = float("nan")
    calibration = parse_calibration(_upstream_file())
    broken = RigCalibration(calibration.calibrated_at, {
        "scene": CameraCalibration("scene", CameraKind.SCENE, bad, "left_arm_base")})  # fmt: skip
    with pytest.raises(CalibrationFileError, match=r"cameras\.scene\.extrinsics"):
        write_calibration(path, broken)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.is_file()] == [path.name]  # no temp file


@pytest.mark.parametrize("rvec", [[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [0.0, math.pi, 0.0],
                                  [math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0.0],
                                  [1.0, 2.0, -0.5]])  # fmt: skip
def test_rotation_vectors_agree_with_opencv(rvec: list[float]) -> None:
    rotation = cv2.Rodrigues(np.array(rvec))[0]
    ours = cv2.Rodrigues(np.array(rotation_vector(rotation)))[0]
    assert np.allclose(ours, rotation, atol=1e-9)


def test_a_failed_camera_reads_as_not_calibrated() -> None:
    data = _upstream_file()
    data["cameras"]["scene_camera"]["extrinsics"] = {"success": False}
    scene = parse_calibration(data).cameras["scene_camera"]
    assert not scene.is_calibrated and scene.transform is None
