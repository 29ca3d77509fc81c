"""Validation of poses and calibration: fk_valid, calibration_present, calibration_age_days."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from raiden_platform.conversion import layout
from raiden_platform.conversion.validation import (
    ValidationReport,
    ValidationThresholds,
    validate_episode,
)
from tests.conversion.processed_fixture import (
    EpisodeData,
    episode_data,
    write_episode,
    write_manifest,
)


def _validate(tmp_path: Path, data: EpisodeData) -> ValidationReport:
    paths = write_episode(tmp_path, data)
    return validate_episode(paths.raw, paths.processed, ValidationThresholds())


def test_joints_outside_model_and_rig_limits_make_fk_an_error(tmp_path: Path) -> None:
    data = episode_data()
    data.lowdim["follower_right_joint_cmd"][7, 2] = 4.0  # a wrapped or mis-zeroed encoder
    report = _validate(tmp_path / "a", data)
    check = report.result("fk_valid")
    assert not check.passed and check.severity == "error" and not report.passed
    assert "follower_right_joint_cmd joint 3 = 4.000 rad at frame 7" in check.message
    # The rig allows joint 3 up to 3.6 rad where the MJCF says 3.13: the wider counts.
    assert "outside [-0.100, 3.600] (yam_4310_linear's range and the rig's limits)" in (
        check.message
    )
    assert check.measured_value is not None and abs(check.measured_value - 0.4) < 1e-6
    data.lowdim["follower_right_joint_cmd"][7, 2] = 3.5  # past the model, inside the rig
    assert _validate(tmp_path / "b", data).result("fk_valid").passed
    del data.metadata["joint_limits"]  # the model alone: 3.5 is 0.37 past its 3.13
    alone = _validate(tmp_path / "c", data).result("fk_valid")
    assert not alone.passed and "(yam_4310_linear's range)" in alone.message


def test_a_nan_pose_is_an_fk_error(tmp_path: Path) -> None:
    data = episode_data()
    data.lowdim[layout.POSE_PREFIX + "left"][3, 0, 3] = np.nan
    check = _validate(tmp_path, data).result("fk_valid")
    assert not check.passed and "ee_pose_left: 1 NaN/inf values" in check.message


def test_clean_poses_pass_and_old_outputs_are_not_checked(tmp_path: Path) -> None:
    data = episode_data()
    assert _validate(tmp_path / "a", data).result("fk_valid").passed
    del data.metadata["kinematics"]
    old = _validate(tmp_path / "b", data).result("fk_valid")
    assert not old.passed and old.severity == "warning" and "not checked" in old.message


def _cameras_json(tmp_path: Path, calibrated: dict[str, bool]) -> None:
    processed = tmp_path / "processed" / "pick_cube" / "0000"
    entries = [{"name": c, "extrinsics": {"calibrated": True} if ok else
                {"calibrated": False, "reason": "not in the calibration"}}
               for c, ok in calibrated.items()]  # fmt: skip
    (processed / layout.CAMERAS_FILE).write_text(json.dumps({"cameras": entries}))
    write_manifest(processed)


def test_asked_for_extrinsics_without_calibration_warn(tmp_path: Path) -> None:
    data = episode_data()
    quiet = _validate(tmp_path / "a", data).result("calibration_present")
    assert quiet.passed and "no camera's extrinsics asked for" in quiet.message
    paths = write_episode(tmp_path / "b", data)
    _cameras_json(tmp_path / "b", {"scene": True, "left_wrist": False})
    asked = ValidationThresholds(extrinsics_cameras=("left_wrist",))
    check = validate_episode(paths.raw, paths.processed, asked).result("calibration_present")
    assert not check.passed and check.severity == "warning"
    assert check.message == "1 of 1 cameras uncalibrated (left_wrist: not in the calibration)"


def test_a_calibrated_episode_asks_for_every_camera_and_ages(tmp_path: Path) -> None:
    data = episode_data()
    data.metadata["calibration"] |= {"calibrated": True, "problem": None, "age_days": 45.2,
                                     "calibrated_at": "2026-11-01T00:00:00+00:00"}  # fmt: skip
    paths = write_episode(tmp_path, data)
    _cameras_json(tmp_path, {"scene": True, "left_wrist": False})
    report = validate_episode(paths.raw, paths.processed, ValidationThresholds())
    assert not report.result("calibration_present").passed
    age = report.result("calibration_age_days")
    assert not age.passed and age.severity == "warning" and age.measured_value == 45.2
    assert "45.2 days old" in age.message and report.passed, report.blocking
    fresh = ValidationThresholds(max_calibration_age_days=60)
    assert validate_episode(paths.raw, paths.processed, fresh).result("calibration_age_days").passed
