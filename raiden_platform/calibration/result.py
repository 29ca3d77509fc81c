"""A solved rig as the calibration file's typed result (kinematics.calibration), written in
upstream's calibration_results.json layout, and the one-line reasons a result is not stored."""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

from raiden_platform.calibration.solve import WRIST_ROLES, RigSolution
from raiden_platform.charuco import BoardSpec
from raiden_platform.kinematics.calibration import CameraCalibration, CameraKind, RigCalibration


def intrinsics_block(camera_matrix: list[list[float]], distortion: list[float],
                     size: tuple[int, int], source: str) -> dict[str, Any]:  # fmt: skip
    """Upstream's per-camera `intrinsics` (SDK factory values; conversion uses its own)."""
    return {"camera_matrix": camera_matrix, "distortion_coeffs": list(distortion),
            "image_size": list(size), "source": source}  # fmt: skip


def to_rig_calibration(
    solution: RigSolution,
    board: BoardSpec,
    *,
    serials: Mapping[str, str] | None = None,
    intrinsics: Mapping[str, dict[str, Any]] | None = None,
    calibrated_at: datetime | None = None,
) -> RigCalibration:
    cameras = {}
    for name, solved in solution.cameras.items():
        wrist = solved.kind == "hand_eye"
        cameras[name] = CameraCalibration(
            name=name,
            kind=CameraKind.WRIST if wrist else CameraKind.SCENE,
            transform=solved.transform,
            reference_frame=solved.reference_frame,
            arm=WRIST_ROLES.get(solved.role) if wrist else None,
            reprojection_error_px=solved.rms_px,
            poses_used=len(solved.used),
            poses_rejected=len(solved.rejected),
            method=solved.method,
            serial_number=(serials or {}).get(name),
            intrinsics=(intrinsics or {}).get(name),
        )
    seen = sum(any(c.views.get(n) is not None for n in solution.cameras)
               for c in solution.observations)  # fmt: skip
    total = len(solution.observations)
    quality = {"overall_success": solution.ok, "poses_collected": total,
               "poses_with_detections": seen,
               "detection_rate": seen / total if total else 0.0}  # fmt: skip
    return RigCalibration(
        calibrated_at=calibrated_at or datetime.now(UTC),
        cameras=cameras,
        T_left_from_right=solution.left_base_from_right_base,
        charuco_config=board.to_json(),
        quality_metrics=quality,
    )


def failure_message(solution: RigSolution) -> str:
    """One line: each camera that cannot be stored, why, and which poses saw the board."""
    parts = []
    for name, camera in solution.cameras.items():
        if camera.problem is None:
            continue
        saw = ", ".join(camera.saw_board) or "none"
        missed = ", ".join(camera.missed_board) or "none"
        parts.append(f"{name}: {camera.problem} (saw the board: {saw}; did not: {missed})")
    return "calibration not stored: " + "; ".join(parts)
