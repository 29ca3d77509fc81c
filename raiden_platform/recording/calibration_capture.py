"""Calibration on the rig: the pose list (upstream's calibration_poses.json), and the capture
that moves the followers through it, grabs a frame per camera at each pose and finds the
board in it. Solving is raiden_platform.calibration; this is the part that touches devices.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.atomic_files import write_json_atomic
from raiden_platform.calibration.detection import BoardDetector, BoardView
from raiden_platform.calibration.solve import PoseObservation
from raiden_platform.charuco import BoardSpec
from raiden_platform.devices.camera import Camera
from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.errors import ConfigError, DeviceError
from raiden_platform.kinematics.model import ArmKinematics
from raiden_platform.rig_devices import RigDevices

logger = logging.getLogger(__name__)

POSES_VERSION = "1.0"
STILL_RAD = 2e-4
STILL_WINDOW_S = 0.1
STILL_TIMEOUT_S = 5.0
SIDE_KEYS = {"left": "follower_l", "right": "follower_r"}


@dataclass(frozen=True, slots=True)
class CalibrationPose:
    name: str
    #: Per side ("left", "right"): 6 joints and the gripper (rad), as the followers read them.
    joints: Mapping[str, tuple[float, ...]]


def poses_json(poses: Sequence[CalibrationPose], board: BoardSpec,
               targets: Sequence[str]) -> dict[str, Any]:  # fmt: skip
    now = datetime.now(UTC).isoformat()
    entries = [
        {"id": i, "name": p.name, "timestamp": now, "notes": "",
         **{SIDE_KEYS[side]: list(q) for side, q in p.joints.items()}}
        for i, p in enumerate(poses)
    ]  # fmt: skip
    return {"version": POSES_VERSION, "charuco_config": board.to_json(), "poses": entries,
            "calibration_targets": list(targets), "board_mount": "fixed", "created": now,
            "last_modified": now}  # fmt: skip


def save_poses(path: Path, poses: Sequence[CalibrationPose], board: BoardSpec,
               targets: Sequence[str]) -> None:  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, poses_json(poses, board, targets))


def load_poses(path: Path) -> tuple[list[CalibrationPose], BoardSpec]:
    """The poses and the board of a calibration_poses.json; one ConfigError naming the file
    and the field if it cannot be used."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"calibration poses {path}: does not exist (record them with "
                          "`raiden calibrate poses`)") from None  # fmt: skip
    except (OSError, ValueError) as exc:
        raise ConfigError(f"calibration poses {path}: not readable JSON ({exc})") from None
    where = f"calibration poses {path}"
    if not isinstance(data, dict) or data.get("version") != POSES_VERSION:
        raise ConfigError(f"{where}: version: expected {POSES_VERSION!r}")
    try:
        board = BoardSpec.from_json(data.get("charuco_config") or {})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: charuco_config: {exc}") from None
    poses = []
    for index, entry in enumerate(data.get("poses") or []):
        joints = {}
        for side, key in SIDE_KEYS.items():
            value = entry.get(key) if isinstance(entry, dict) else None
            if value is None:
                continue
            if (
                not isinstance(value, list)
                or len(value) not in (6, 7)
                or not all(isinstance(v, int | float) and np.isfinite(v) for v in value)
            ):
                message = f"{where}: poses[{index}].{key}: expected 6 or 7 numbers"
                raise ConfigError(message)
            joints[side] = tuple(float(v) for v in value)
        poses.append(CalibrationPose(str(entry.get("name", f"pose_{index}")), joints))
    if not poses:
        raise ConfigError(f"{where}: poses: the list is empty")
    return poses, board


def _fresh_frame(camera: Camera, timeout_s: float = 2.0) -> Any:
    """A frame captured after this call: drain what is queued, then wait for the next."""
    while camera.grab(timeout_s=0.0) is not None:
        pass
    frame = camera.grab(timeout_s=timeout_s)
    if frame is None:
        raise DeviceError(f"camera {camera.name!r} gave no frame", device=camera.name)
    return frame


def _joints(followers: Mapping[str, YamArm]) -> dict[str, npt.NDArray[np.float64]]:
    return {side: np.array(arm.get_observations().joint_pos, dtype=np.float64)
            for side, arm in followers.items()}  # fmt: skip


def _wait_until_still(followers: Mapping[str, YamArm]) -> dict[str, npt.NDArray[np.float64]]:
    """The followers' joints once no joint moved more than STILL_RAD in STILL_WINDOW_S (an
    arm still creeping towards its goal would put the picture and the FK apart)."""
    deadline = time.monotonic() + STILL_TIMEOUT_S
    last = _joints(followers)
    while True:
        time.sleep(STILL_WINDOW_S)
        now = _joints(followers)
        moved = max(float(np.max(np.abs(now[s] - last[s]))) for s in now) if now else 0.0
        if moved < STILL_RAD:
            return now
        if time.monotonic() > deadline:
            logger.warning("followers still moving (%.4f rad in %.1f s); capturing anyway",
                           moved, STILL_WINDOW_S)  # fmt: skip
            return now
        last = now


def capture(
    devices: RigDevices,
    poses: Sequence[CalibrationPose],
    detectors: Mapping[str, BoardDetector],
    *,
    move_s: float = 3.0,
    settle_s: float = 0.8,
    on_pose: Callable[[int, PoseObservation], None] | None = None,
) -> list[PoseObservation]:
    """Move both followers to each pose together, wait, grab one frame per camera, detect.
    The grasp poses come from FK of the joints the followers *measure* there."""
    followers = {arm.config.side.value: arm for arm in devices.followers()}
    models = {side: ArmKinematics.from_model(arm.config.model) for side, arm in followers.items()}
    observations = []
    for index, pose in enumerate(poses):
        movers = [
            threading.Thread(
                target=followers[side].move_to,
                args=(np.array(q[:6]), move_s),
                name=f"calibrate-{side}",
                daemon=True,
            )
            for side, q in pose.joints.items()
            if side in followers
        ]
        for mover in movers:
            mover.start()
        for mover in movers:
            mover.join()
        time.sleep(settle_s)
        before = _wait_until_still(followers)
        frames = {name: _fresh_frame(devices.cameras[name]) for name in detectors}
        after = _joints(followers)
        grasps = {
            side: models[side].grasp_poses(((before[side] + after[side]) / 2).reshape(1, 6))[0]
            for side in followers
        }
        views: dict[str, BoardView | None] = {}
        for name, detector in detectors.items():
            views[name] = detector.detect(frames[name].color)
        observation = PoseObservation(pose.name, grasps, views)
        seen_by = ", ".join(n for n, v in views.items() if v is not None) or "no camera"
        logger.info("pose %s: board seen by %s", pose.name, seen_by)
        observations.append(observation)
        if on_pose is not None:
            on_pose(index, observation)
    return observations
