"""End-effector poses and camera extrinsics of a processed episode (upstream-spec §3.3).

Per follower (by side): the grasp-site pose of the measured and of the commanded joints on
the grid, in that arm's own base, as (N, 4, 4) and in upstream's 26-D layout (`actual_poses`,
`action`: `[pos3, rot9 row-major, grip]` per arm, left first). With a calibration:
`T_left_from_right`, each scene camera's static camera -> left-arm-base transform, and per
wrist camera `extrinsics/<camera>.npy` (N, 4, 4), camera -> left arm base at each frame's own
capture time (the joints are interpolated there, not at the grid time). Cameras whose images
conversion turns by 180 degrees get the turned frame, `T · R_z(180)`, so the transform, the
turned image and the turned intrinsics agree. Without a usable calibration nothing pretends:
each camera says `calibrated: false` and why.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from datetime import UTC
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout
from raiden_platform.conversion.align import align
from raiden_platform.conversion.inputs import Follower, RawEpisode, RobotArrays, joint_keys
from raiden_platform.episode import CALIBRATION_FILE
from raiden_platform.errors import CalibrationFileError
from raiden_platform.kinematics.calibration import CameraKind, RigCalibration, parse_calibration
from raiden_platform.kinematics.poses import ROT_Z_180, pose_vectors

if TYPE_CHECKING:
    from raiden_platform.kinematics.model import ArmKinematics

logger = logging.getLogger(__name__)
Float64Array = npt.NDArray[np.float64]
WRIST_ROLES = {"left_wrist": "left", "right_wrist": "right"}
NO_SNAPSHOT = "the episode has no calibration snapshot"


@dataclass(frozen=True, slots=True)
class EpisodePoses:
    lowdim: dict[str, npt.NDArray[Any]]
    #: camera -> its cameras.json "extrinsics" entry
    cameras: dict[str, dict[str, Any]]
    #: camera -> (N, 4, 4) for extrinsics/<camera>.npy
    per_frame: dict[str, Float64Array] = field(default_factory=dict)
    #: metadata.json's "calibration" (and cameras.json's)
    summary: dict[str, Any] = field(default_factory=dict)


def load_episode_calibration(raw: RawEpisode) -> tuple[RigCalibration | None, str | None]:
    """The calibration the episode snapshotted (metadata, else the file beside it), or None
    and why not."""
    path = (raw.files_dir or raw.raw_dir) / CALIBRATION_FILE
    data: Any = raw.metadata.calibration
    if data is None:
        if not path.is_file():
            return None, NO_SNAPSHOT
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            return None, f"calibration file {path}: (file): not readable JSON ({exc})"
    try:
        return parse_calibration(data, str(path)), None
    except CalibrationFileError as exc:
        logger.warning("%s: %s; poses are written uncalibrated", raw.raw_dir, exc)
        return None, str(exc)


def _kinematics(model: str) -> ArmKinematics:
    from raiden_platform.kinematics.model import ArmKinematics  # MuJoCo only when converting

    return ArmKinematics.from_model(model)


def _arm_poses(follower: Follower, resampled: dict[str, Float64Array]
               ) -> tuple[Float64Array, Float64Array, Float64Array, Float64Array]:  # fmt: skip
    kinematics = _kinematics(follower.model)
    measured_key, commanded_key = joint_keys(follower)
    measured, commanded = resampled[measured_key], resampled[commanded_key]
    return (kinematics.grasp_poses(measured[:, :6]), measured[:, 6],
            kinematics.grasp_poses(commanded[:, :6]), commanded[:, 6])  # fmt: skip


def _frame_times(times: npt.NDArray[np.int64], grid: npt.NDArray[np.int64],
                 robot_times: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:  # fmt: skip
    """Each slot's capture time (the grid time where the slot has no frame), inside the
    robot data (never extrapolated)."""
    at = np.where(times >= 0, times, grid)
    return np.clip(at, robot_times[0], robot_times[-1])


def _uncalibrated(reason: str) -> dict[str, Any]:
    return {"calibrated": False, "reason": reason}


def _turned(transform: Float64Array, rotation_deg: int) -> Float64Array:
    return transform @ ROT_Z_180 if rotation_deg == 180 else transform


def episode_poses(
    raw: RawEpisode,
    robot: RobotArrays,
    resampled: dict[str, Float64Array],
    grid: npt.NDArray[np.int64],
    frame_times: dict[str, npt.NDArray[np.int64]],
    rotations: dict[str, int],
) -> EpisodePoses:
    """Poses and extrinsics for the episode; `frame_times` are each camera's frame times on
    the grid's clock (-1 where a slot has no frame), `rotations` the turn conversion applies."""
    lowdim: dict[str, npt.NDArray[Any]] = {}
    actual, action = [], []
    for follower in raw.followers:
        measured, grip, commanded, grip_cmd = _arm_poses(follower, resampled)
        lowdim[layout.POSE_PREFIX + follower.side] = measured
        lowdim[layout.POSE_CMD_PREFIX + follower.side] = commanded
        actual.append(pose_vectors(measured, grip))
        action.append(pose_vectors(commanded, grip_cmd))
    lowdim[layout.ACTUAL_POSES_KEY] = np.concatenate(actual, axis=1)
    lowdim[layout.ACTION_KEY] = np.concatenate(action, axis=1)

    calibration, problem = load_episode_calibration(raw)
    summary: dict[str, Any] = {"calibrated": calibration is not None, "problem": problem,
                               "snapshot": problem != NO_SNAPSHOT,
                               "calibrated_at": None, "age_days": None,
                               "T_left_from_right": None}  # fmt: skip
    if calibration is None:
        reason = problem or "no calibration"
        return EpisodePoses(lowdim, {n: _uncalibrated(reason) for n in raw.camera_files}, {},
                            summary)  # fmt: skip
    summary["calibrated_at"] = calibration.calibrated_at.isoformat()
    started = raw.metadata.started_at
    started = started if started.tzinfo is not None else started.replace(tzinfo=UTC)
    age_s = (started - calibration.calibrated_at).total_seconds()
    summary["age_days"] = round(age_s / 86400, 3)
    left_from_right = calibration.T_left_from_right
    if left_from_right is not None:
        lowdim[layout.T_LEFT_FROM_RIGHT_KEY] = left_from_right
        summary["T_left_from_right"] = left_from_right.tolist()
    followers = {f.side: f for f in raw.followers}
    robot_times = np.asarray(robot["timestamps"], dtype=np.int64)
    cameras: dict[str, dict[str, Any]] = {}
    per_frame: dict[str, Float64Array] = {}
    for name in raw.camera_files:
        entry = calibration.cameras.get(name)
        rotation = rotations.get(name, 0)
        role = str(raw.camera_configs.get(name, {}).get("role", ""))
        if entry is None or entry.transform is None:
            cameras[name] = _uncalibrated("not in the calibration" if entry is None
                                          else "its calibration failed")  # fmt: skip
        elif entry.kind is CameraKind.SCENE:
            if not entry.in_left_base:
                cameras[name] = _uncalibrated(f"calibrated in the {entry.reference_frame} "
                                              "frame, not the left arm's base")  # fmt: skip
            else:
                cameras[name] = {"calibrated": True, "per_frame": False, "frame": "left_arm_base",
                                 "T_base_from_camera": _turned(entry.transform, rotation).tolist(),
                                 "reprojection_error_px": entry.reprojection_error_px}  # fmt: skip
        elif (side := WRIST_ROLES.get(role, entry.arm)) not in followers:
            cameras[name] = _uncalibrated(f"a wrist camera on the {side} arm, which this "
                                          "episode has no follower for")  # fmt: skip
        elif entry.arm not in (None, side):
            cameras[name] = _uncalibrated(f"calibrated on the {entry.arm} arm, but its role "
                                          f"is {role}")  # fmt: skip
        elif side == "right" and left_from_right is None:  # upstream: silently right base
            cameras[name] = _uncalibrated("the calibration has no right -> left base transform")
        else:
            follower = followers[side]
            times = _frame_times(frame_times[name], grid, robot_times)
            key = joint_keys(follower)[0]
            joints = align({"timestamps": robot_times, key: robot[key]}, times)[key][:, :6]
            grasp = _kinematics(follower.model).grasp_poses(joints)
            if side == "right" and left_from_right is not None:
                grasp = left_from_right @ grasp
            hand_eye = _turned(entry.transform, rotation)
            per_frame[name] = grasp @ hand_eye
            cameras[name] = {"calibrated": True, "per_frame": True, "frame": "left_arm_base",
                             "file": f"{layout.EXTRINSICS_DIR}/{name}.npy",
                             "arm": follower.name, "T_grasp_from_camera": hand_eye.tolist(),
                             "reprojection_error_px": entry.reprojection_error_px}  # fmt: skip
    return EpisodePoses(lowdim, cameras, per_frame, summary)
