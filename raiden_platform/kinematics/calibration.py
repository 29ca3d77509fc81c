"""The rig's calibration result, typed, read from and written as upstream's
`calibration_results.json` (upstream-spec §7.3), so either toolkit reads the other's file.

Frames and directions (every transform maps coordinates of its second frame into its first):

* wrist camera: `transform` = T_grasp_from_camera, the camera in the grasp site (`grasp_site`)
  frame of its arm, for the raw (un-turned) image; upstream's `hand_eye_calibration`.
* scene camera: `transform` = T_<reference_frame>_from_camera; usable as extrinsics when the
  reference frame is `left_arm_base`; upstream's `extrinsics`.
* `T_left_from_right` maps right-arm-base coordinates into the left arm's base.

**The direction trap.** Upstream's file stores `bimanual_transform.right_base_to_left_base`,
but despite its name that matrix maps *left*-base coordinates into the right base
(T_right_from_left); upstream's consumers invert it. We read it inverted and write it
inverted, so `T_left_from_right` here is what its name says.

Our additions ride along as extra keys upstream ignores: per camera `arm`,
`reprojection_error_px` and `num_poses_rejected`. A file that cannot be used raises one
CalibrationFileError naming the file and the field; reading never changes anything.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from raiden_platform.atomic_files import write_json_atomic
from raiden_platform.errors import CalibrationFileError
from raiden_platform.kinematics.poses import invert

FORMAT_VERSION = "1.0"
COORDINATE_FRAME = "left_arm_base"
GRASP_FRAME = "grasp_site"
ORTHONORMAL_TOLERANCE = 1e-5
Matrix = NDArray[np.float64]


class CameraKind(StrEnum):
    WRIST = "wrist"  # upstream "hand_eye"
    SCENE = "scene"


@dataclass(frozen=True, slots=True)
class CameraCalibration:
    name: str
    kind: CameraKind
    #: (4, 4) camera -> `reference_frame` (see the module doc); None: calibration failed.
    transform: Matrix | None
    reference_frame: str
    #: The arm a wrist camera rides on ("left" / "right"); None for scene cameras.
    arm: str | None = None
    reprojection_error_px: float | None = None
    poses_used: int = 0
    poses_rejected: int = 0
    method: str | None = None
    serial_number: str | None = None
    #: Upstream's intrinsics block, kept as read (conversion uses the recording's).
    intrinsics: dict[str, Any] | None = None

    @property
    def is_calibrated(self) -> bool:
        return self.transform is not None

    @property
    def in_left_base(self) -> bool:
        """A scene camera whose transform is camera -> left arm base."""
        return self.kind is CameraKind.SCENE and self.reference_frame == COORDINATE_FRAME


@dataclass(frozen=True, slots=True)
class RigCalibration:
    calibrated_at: datetime
    cameras: dict[str, CameraCalibration]
    #: (4, 4) right-arm-base coordinates -> left-arm-base; None when not calibrated.
    T_left_from_right: Matrix | None = None
    charuco_config: dict[str, Any] | None = None
    quality_metrics: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def age_days(self, now: datetime | None = None) -> float:
        return ((now or datetime.now(UTC)) - self.calibrated_at).total_seconds() / 86400


# --- reading --------------------------------------------------------------------------------


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, problem: str) -> CalibrationFileError:
        return CalibrationFileError(self.source, where, problem)

    def obj(self, value: Any, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, not {type(value).__name__}")
        return value

    def get(self, parent: dict[str, Any], key: str, where: str) -> Any:
        if key not in parent:
            raise self.fail(f"{where}.{key}" if where else key, "missing")
        return parent[key]

    def numbers(self, value: Any, shape: tuple[int, ...], where: str) -> Matrix:
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(where, f"expected numbers of shape {shape}") from None
        if array.shape != shape:
            raise self.fail(where, f"expected shape {shape}, not {array.shape}")
        if not np.all(np.isfinite(array)):
            raise self.fail(where, "not finite (NaN or infinity)")
        return array

    def rotation(self, value: Any, where: str) -> Matrix:
        r = self.numbers(value, (3, 3), where)
        error = float(np.max(np.abs(r @ r.T - np.eye(3))))
        if error > ORTHONORMAL_TOLERANCE or np.linalg.det(r) < 0:
            raise self.fail(where, f"not a rotation (orthonormality error {error:.2g}, "
                                   f"det {np.linalg.det(r):.3f})")  # fmt: skip
        return r

    def rigid(self, value: Any, where: str) -> Matrix:
        t = self.numbers(value, (4, 4), where)
        self.rotation(t[:3, :3], where + "[:3,:3]")
        if not np.allclose(t[3], [0, 0, 0, 1], atol=ORTHONORMAL_TOLERANCE):
            raise self.fail(where, f"last row is {t[3].tolist()}, not [0, 0, 0, 1]")
        return t

    def transform(self, block: dict[str, Any], where: str) -> Matrix | None:
        if block.get("success", True) is not True:
            return None
        t = np.eye(4)
        t[:3, :3] = self.rotation(self.get(block, "rotation_matrix", where),
                                  f"{where}.rotation_matrix")  # fmt: skip
        t[:3, 3] = self.numbers(self.get(block, "translation_vector", where), (3,),
                                f"{where}.translation_vector")  # fmt: skip
        return t

    def count(self, camera: dict[str, Any], key: str, where: str) -> int:
        value = camera.get(key, 0)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise self.fail(f"{where}.{key}", f"expected a count, not {value!r}")
        return value


def _camera(reader: _Reader, name: str, value: Any) -> CameraCalibration:
    where = f"cameras.{name}"
    camera = reader.obj(value, where)
    kind_name = reader.get(camera, "type", where)
    if kind_name == "hand_eye":
        kind, block_key, frame = CameraKind.WRIST, "hand_eye_calibration", GRASP_FRAME
    elif kind_name == "scene":
        kind, block_key, frame = CameraKind.SCENE, "extrinsics", COORDINATE_FRAME
    else:
        raise reader.fail(f"{where}.type", f"expected 'hand_eye' or 'scene', not {kind_name!r}")
    block = reader.obj(reader.get(camera, block_key, where), f"{where}.{block_key}")
    transform = reader.transform(block, f"{where}.{block_key}")
    if kind is CameraKind.SCENE:
        frame = str(block.get("reference_frame", COORDINATE_FRAME))
    arm = camera.get("arm")
    if kind is CameraKind.WRIST and arm is None:
        arm = "right" if "right" in name else "left"  # upstream's rule: by the camera's name
    if arm not in (None, "left", "right"):
        raise reader.fail(f"{where}.arm", f"expected 'left' or 'right', not {arm!r}")
    error = camera.get("reprojection_error_px")
    if error is not None and (not isinstance(error, int | float) or not math.isfinite(error)
                              or error < 0):  # fmt: skip
        raise reader.fail(f"{where}.reprojection_error_px", f"not a pixel error: {error!r}")
    intrinsics = camera.get("intrinsics")
    return CameraCalibration(
        name=name,
        kind=kind,
        transform=transform,
        reference_frame=frame,
        arm=arm if kind is CameraKind.WRIST else None,
        reprojection_error_px=None if error is None else float(error),
        poses_used=reader.count(camera, "num_poses_used", where),
        poses_rejected=reader.count(camera, "num_poses_rejected", where),
        method=block.get("method"),
        serial_number=None if camera.get("serial_number") is None
        else str(camera["serial_number"]),
        intrinsics=intrinsics if isinstance(intrinsics, dict) else None,
    )  # fmt: skip


_KNOWN_KEYS = {"version", "timestamp", "coordinate_frame", "charuco_config", "cameras",
               "quality_metrics", "bimanual_transform"}  # fmt: skip


def parse_calibration(
    data: Any, source: str = "calibration", *, cameras: Iterable[str] = ()
) -> RigCalibration:
    """A calibration from upstream's JSON layout. `cameras` must all be in it."""
    reader = _Reader(source)
    top = reader.obj(data, "(top level)")
    version = reader.get(top, "version", "")
    if version != FORMAT_VERSION:
        raise reader.fail("version", f"unknown format version {version!r} "
                                     f"(this build reads {FORMAT_VERSION!r})")  # fmt: skip
    frame = top.get("coordinate_frame", COORDINATE_FRAME)
    if frame != COORDINATE_FRAME:
        raise reader.fail("coordinate_frame", f"expected {COORDINATE_FRAME!r}, not {frame!r}")
    stamp = reader.get(top, "timestamp", "")
    try:
        calibrated_at = datetime.fromisoformat(str(stamp))
    except ValueError:
        raise reader.fail("timestamp", f"not an ISO date and time: {stamp!r}") from None
    if calibrated_at.tzinfo is None:  # upstream writes local time without a zone
        calibrated_at = calibrated_at.astimezone(UTC)
    found = reader.obj(reader.get(top, "cameras", ""), "cameras")
    parsed = {name: _camera(reader, name, value) for name, value in found.items()}
    left_from_right = None
    if "bimanual_transform" in top:
        bimanual = reader.obj(top["bimanual_transform"], "bimanual_transform")
        stored = reader.rigid(reader.get(bimanual, "right_base_to_left_base", "bimanual_transform"),
                              "bimanual_transform.right_base_to_left_base")  # fmt: skip
        left_from_right = invert(stored)  # the trap: the stored matrix is T_right_from_left
    for name in cameras:
        if name not in found:
            raise reader.fail(f"cameras.{name}", "missing (the rig has this camera)")
    return RigCalibration(
        calibrated_at=calibrated_at,
        cameras=parsed,
        T_left_from_right=left_from_right,
        charuco_config=top.get("charuco_config"),
        quality_metrics=top.get("quality_metrics"),
        extra={k: v for k, v in top.items() if k not in _KNOWN_KEYS},
    )


def read_calibration(path: Path, *, cameras: Iterable[str] = ()) -> RigCalibration:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationFileError(str(path), "(file)", "does not exist") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CalibrationFileError(str(path), "(file)", f"not readable JSON ({exc})") from None
    return parse_calibration(data, str(path), cameras=cameras)


# --- writing --------------------------------------------------------------------------------


def rotation_vector(rotation: Matrix) -> list[float]:
    """Axis times angle (rad), as cv2.Rodrigues gives it; robust near 180 degrees."""
    w, x, y, z = _quaternion(rotation)
    norm = math.sqrt(x * x + y * y + z * z)
    if norm < 1e-12:
        return [0.0, 0.0, 0.0]
    angle = 2 * math.atan2(norm, w)
    return [angle * x / norm, angle * y / norm, angle * z / norm]


def _quaternion(r: Matrix) -> tuple[float, float, float, float]:
    # The largest of w, x, y, z first (Shepperd), then the others from it; w >= 0.
    trace = float(np.trace(r))
    diag = [trace, float(r[0, 0]), float(r[1, 1]), float(r[2, 2])]
    i = int(np.argmax(diag))
    if i == 0:
        s = 2 * math.sqrt(1 + trace)
        q = (s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif i == 1:
        s = 2 * math.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = ((r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif i == 2:
        s = 2 * math.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2 * math.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4)
    w, x, y, z = (float(v) for v in q)
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def _block(transform: Matrix | None, **more: Any) -> dict[str, Any]:
    if transform is None:
        return {"success": False, **more}
    return {"success": True, "rotation_matrix": transform[:3, :3].tolist(),
            "translation_vector": transform[:3, 3].tolist(),
            "rotation_vector": rotation_vector(transform[:3, :3]), **more}  # fmt: skip


def _camera_json(camera: CameraCalibration) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "hand_eye" if camera.kind is CameraKind.WRIST else "scene"}
    if camera.serial_number is not None:
        out["serial_number"] = camera.serial_number
    if camera.intrinsics is not None:
        out["intrinsics"] = camera.intrinsics
    out["num_poses_used"] = camera.poses_used
    method = {"method": camera.method} if camera.method else {}
    if camera.kind is CameraKind.WRIST:
        out["hand_eye_calibration"] = _block(camera.transform, **method)
        out["arm"] = camera.arm
    else:
        out["extrinsics"] = _block(camera.transform, reference_frame=camera.reference_frame,
                                   **method)  # fmt: skip
    out["num_poses_rejected"] = camera.poses_rejected
    if camera.reprojection_error_px is not None:
        out["reprojection_error_px"] = camera.reprojection_error_px
    return out


def calibration_json(calibration: RigCalibration) -> dict[str, Any]:
    """Upstream's calibration_results.json layout (plus our extra keys)."""
    out: dict[str, Any] = {
        "version": FORMAT_VERSION,
        "timestamp": calibration.calibrated_at.isoformat(),
        "coordinate_frame": COORDINATE_FRAME,
    }
    if calibration.charuco_config is not None:
        out["charuco_config"] = calibration.charuco_config
    out["cameras"] = {n: _camera_json(c) for n, c in calibration.cameras.items()}
    if calibration.quality_metrics is not None:
        out["quality_metrics"] = calibration.quality_metrics
    if calibration.T_left_from_right is not None:
        out["bimanual_transform"] = {
            # The trap, kept for upstream's readers: this matrix maps left-base coordinates
            # into the right base, whatever its name says.
            "right_base_to_left_base": invert(calibration.T_left_from_right).tolist(),
            "computed_from_calibration": True,
            "description": "maps left-arm-base coordinates into the right arm's base; "
                           "invert it for right -> left",
        }  # fmt: skip
    return {**out, **calibration.extra}


def write_calibration(path: Path, calibration: RigCalibration) -> None:
    """Check that the result reads back, then replace `path` atomically (all or nothing)."""
    data = calibration_json(calibration)
    parse_calibration(json.loads(json.dumps(data)), str(path))
    write_json_atomic(path, data)
