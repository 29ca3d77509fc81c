"""A known calibration put into a recorded raw episode, as the recorder snapshots one: in
metadata.json and beside it as calibration_results.json, with the manifest rewritten."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np

from raiden_platform.episode import MANIFEST_FILE
from raiden_platform.kinematics.calibration import (
    CameraCalibration,
    CameraKind,
    RigCalibration,
    calibration_json,
)
from raiden_platform.recording.episode_writer import build_manifest


def rigid(rvec: list[float], t: list[float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(np.array(rvec, dtype=float))[0]
    out[:3, 3] = t
    return out


#: The right arm's base 0.62 m along the left base's x, turned (172 deg) to face it.
LEFT_FROM_RIGHT = rigid([0.0, 0.0, 3.0], [0.62, 0.03, 0.01])
#: A wrist camera in its grasp site's frame (raw, un-turned image).
HAND_EYE = rigid([0.2, -0.1, 1.6], [0.01, -0.06, -0.08])
#: The scene camera 1 m above the table between the arms, looking down at them.
SCENE = rigid([np.pi, 0.0, 0.0], [0.31, 0.0, 1.0])


def known_calibration(age_days: float = 3.0) -> RigCalibration:
    wrist = {"reference_frame": "grasp_site", "poses_used": 15}
    return RigCalibration(
        calibrated_at=datetime.now(UTC) - timedelta(days=age_days),
        cameras={
            "scene": CameraCalibration("scene", CameraKind.SCENE, SCENE, "left_arm_base"),
            "left_wrist": CameraCalibration("left_wrist", CameraKind.WRIST, HAND_EYE, arm="left",
                                            reprojection_error_px=0.2, **wrist),
            "right_wrist": CameraCalibration("right_wrist", CameraKind.WRIST, HAND_EYE,
                                             arm="right", **wrist),
        },
        T_left_from_right=LEFT_FROM_RIGHT,
    )  # fmt: skip


def calibrate_raw(raw: Path, calibration: RigCalibration | None = None) -> None:
    data = calibration_json(calibration or known_calibration())
    metadata = json.loads((raw / "metadata.json").read_text())
    (raw / "metadata.json").write_text(json.dumps(metadata | {"calibration": data}))
    (raw / "calibration_results.json").write_text(json.dumps(data))
    manifest = build_manifest(raw, metadata["episode_id"], complete=True)
    (raw / MANIFEST_FILE).write_text(manifest.model_dump_json())
