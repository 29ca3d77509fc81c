"""A small converted episode on disk, raw and processed, for the validation tests.

`episode_data()` builds everything in memory (two cameras, 20 frames, robot at 100 Hz, a
rosbag2 `.db3` for `scene` and an SVO2 for `left_wrist`); a test breaks one thing in it, then
`write_episode()` writes both directories with manifests that match what was written.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sqlite3
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.atomic_files import sha256_file
from raiden_platform.conversion import layout
from raiden_platform.conversion.align import align
from raiden_platform.conversion.sync import CameraSync
from raiden_platform.kinematics.model import ArmKinematics
from raiden_platform.kinematics.poses import pose_vectors
from raiden_platform.recording.episode_writer import build_manifest
from tests.conversion.svo2_files import regular_times, write_svo2
from tests.fixtures.realsense_bag import OLD_BAG

T0_NS = 1_770_000_000_000_000_000
PERIOD_NS = 33_333_333
ROBOT_PERIOD_NS = 10_000_000
CAMERAS = ("scene", "left_wrist")
ARMS = ("follower_left", "follower_right")
SIDES = ("left", "right")
LOWER = [-2.6, -0.1, -0.1, -1.6, -1.6, -2.1]
UPPER = [2.6, 3.6, 3.6, 1.6, 1.6, 2.1]
WRIST_OFFSET_NS = 1_000_000  # left_wrist frames land 1 ms after the grid
HEIGHT, WIDTH = 6, 8
EPISODE_ID = uuid.UUID("00000000-0000-4000-8000-000000000001")


@dataclass
class EpisodeData:
    grid_ns: npt.NDArray[np.int64]
    camera_ns: dict[str, npt.NDArray[np.int64]]  # timestamps/<camera>.npy; frames per camera
    robot: dict[str, npt.NDArray[Any]]  # raw robot_data.npz
    lowdim: dict[str, npt.NDArray[Any]]  # processed lowdim.npz
    metadata: dict[str, Any]  # processed metadata.json (source_manifest_sha256 set on write)
    depth_valid_fraction: float = 0.9
    containers: dict[str, str] = field(
        default_factory=lambda: {"scene": ".db3", "left_wrist": ".svo2"}
    )


@dataclass(frozen=True)
class EpisodePaths:
    raw: Path
    processed: Path


def robot_arrays(start_ns: int, end_ns: int, period_ns: int = ROBOT_PERIOD_NS
                 ) -> dict[str, npt.NDArray[Any]]:  # fmt: skip
    times = np.arange(start_ns, end_ns + 1, period_ns, dtype=np.int64)
    phase = np.linspace(0.0, 1.0, len(times))[:, None]
    arrays: dict[str, npt.NDArray[Any]] = {"timestamps": times}
    for offset, arm in enumerate(ARMS):
        joints = 0.5 + 0.2 * np.sin(phase * 3 + np.arange(6) + offset)  # inside every limit
        gripper = np.full((len(times), 1), 0.5)
        arrays[f"{arm}_joint_pos"] = joints
        arrays[f"{arm}_gripper_pos"] = gripper
        arrays[f"{arm}_joint_pos_7d"] = np.hstack([joints, gripper]).astype(np.float32)
        arrays[f"{arm}_joint_cmd"] = np.hstack([joints, gripper]).astype(np.float32)
    return arrays


def _poses(lowdim: dict[str, npt.NDArray[Any]]) -> dict[str, npt.NDArray[Any]]:
    """Grasp-site poses as conversion writes them (raiden_platform.conversion.poses)."""
    arm = ArmKinematics.from_model()
    out: dict[str, npt.NDArray[Any]] = {}
    actual, action = [], []
    for name, side in zip(ARMS, SIDES, strict=True):
        measured, commanded = lowdim[f"{name}_joint_pos_7d"], lowdim[f"{name}_joint_cmd"]
        out[layout.POSE_PREFIX + side] = arm.grasp_poses(measured[:, :6])
        out[layout.POSE_CMD_PREFIX + side] = arm.grasp_poses(commanded[:, :6])
        actual.append(pose_vectors(out[layout.POSE_PREFIX + side], measured[:, 6]))
        action.append(pose_vectors(out[layout.POSE_CMD_PREFIX + side], commanded[:, 6]))
    out[layout.ACTUAL_POSES_KEY] = np.concatenate(actual, axis=1)
    out[layout.ACTION_KEY] = np.concatenate(action, axis=1)
    return out


def episode_data(n_frames: int = 20) -> EpisodeData:
    grid = T0_NS + 100_000_000 + np.arange(n_frames, dtype=np.int64) * PERIOD_NS
    camera_ns = {"scene": grid.copy(), "left_wrist": grid + WRIST_OFFSET_NS}
    robot = robot_arrays(T0_NS, int(grid[-1]) + 100_000_000)
    resampled = align(robot, grid)
    lowdim: dict[str, npt.NDArray[Any]] = {layout.GRID_KEY: grid, **resampled}
    lowdim[layout.JOINTS_KEY] = np.hstack([resampled[f"{a}_joint_pos_7d"] for a in ARMS])
    lowdim[layout.JOINTS_CMD_KEY] = np.hstack([resampled[f"{a}_joint_cmd"] for a in ARMS])
    lowdim |= _poses(lowdim)
    stats = {}
    for camera, times in camera_ns.items():
        error = times - grid
        lowdim[layout.SYNC_ERROR_PREFIX + camera] = error
        lowdim[layout.FRAME_INDEX_PREFIX + camera] = np.arange(n_frames, dtype=np.int64)
        stats[camera] = CameraSync(camera, n_frames, 0, 0, int(np.abs(error).max()),
                                   float(np.abs(error).mean())).to_json()  # fmt: skip
    metadata = {
        "episode_id": str(EPISODE_ID), "task": "pick_cube", "instruction": "pick the cube",
        "converter_version": "1.0", "parameters": {"missing_policy": "drop"},
        "frame_count": n_frames, "reference_camera": "scene", "cameras": list(CAMERAS),
        "period_ns": PERIOD_NS,
        "sync": {"cameras": stats, "dropped_slots": 0, "trimmed_slots": 3,
                 "window_ns": [int(grid[0]), int(grid[-1])]},
        "clocks": {camera: {"offset_ns": 0.0, "drift_ppm": 0.0, "samples": 1,
                            "max_residual_ns": 0.0} for camera in CAMERAS},
        "joint_limits": {arm: {"lower": LOWER, "upper": UPPER} for arm in ARMS},
        "kinematics": {arm: {"side": side, "model": "yam_4310_linear", "site": "grasp_site"}
                       for arm, side in zip(ARMS, SIDES, strict=True)},
        "calibration": {"calibrated": False, "snapshot": False,
                        "problem": "the episode has no calibration snapshot",
                        "calibrated_at": None, "age_days": None, "T_left_from_right": None},
    }  # fmt: skip
    return EpisodeData(grid, camera_ns, robot, lowdim, metadata)


def write_db3(path: Path, frames: int) -> Path:
    """A rosbag2 SQLite file with the tables and topic names a RealSense recording has."""
    with contextlib.closing(sqlite3.connect(path)) as db:
        db.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL,"
                   " type TEXT NOT NULL, serialization_format TEXT NOT NULL,"
                   " offered_qos_profiles TEXT NOT NULL)")  # fmt: skip
        db.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,"
                   " timestamp INTEGER NOT NULL, data BLOB NOT NULL)")  # fmt: skip
        topics = ["/device_0/sensor_1/Color_0/image/data", "/device_0/sensor_0/Depth_0/image/data"]
        for topic_id, name in enumerate(topics, start=1):
            db.execute("INSERT INTO topics VALUES (?, ?, 'sensor_msgs/msg/Image', 'cdr', '')",
                       (topic_id, name))  # fmt: skip
            db.executemany(
                "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                [(topic_id, T0_NS + i * PERIOD_NS, bytes(200)) for i in range(frames)],
            )
        db.commit()
    return path


def write_manifest(directory: Path) -> None:
    """(Re)write `directory`'s manifest.json over the files now in it."""
    manifest = build_manifest(directory, EPISODE_ID, complete=True)
    (directory / layout.MANIFEST_FILE).write_text(manifest.model_dump_json(indent=2))


def recommit_raw(paths: EpisodePaths) -> None:
    """After a raw file changed: a new raw manifest, and a processed output that names it (as
    if the change had happened before commit, and conversion after)."""
    write_manifest(paths.raw)
    metadata_path = paths.processed / layout.METADATA_FILE
    metadata = json.loads(metadata_path.read_text())
    metadata["source_manifest_sha256"] = sha256_file(paths.raw / layout.MANIFEST_FILE)
    metadata_path.write_text(json.dumps(metadata, indent=2))
    write_manifest(paths.processed)


def _write_raw(raw: Path, data: EpisodeData) -> None:
    (raw / "cameras").mkdir(parents=True)
    (raw / "metadata.json").write_text(json.dumps({"task_name": "pick_cube",
                                                   "cameras": list(CAMERAS)}))  # fmt: skip
    np.savez(raw / "robot_data.npz", **data.robot)  # type: ignore[arg-type]
    n = len(data.grid_ns) + 6  # the containers hold a few frames the grid trimmed
    for camera, suffix in data.containers.items():
        path = raw / "cameras" / f"{camera}{suffix}"
        if suffix == ".db3":
            write_db3(path, n)
        elif suffix == ".svo2":
            write_svo2(path, regular_times(n))
        else:
            shutil.copyfile(OLD_BAG, path)  # only its index is checked: its frames are its own
    write_manifest(raw)


def _write_processed(processed: Path, data: EpisodeData, raw: Path) -> None:
    rng = np.random.default_rng(0)
    for camera, times in data.camera_ns.items():
        rgb_dir, depth_dir = (
            processed / layout.RGB_DIR / camera,
            processed / layout.DEPTH_DIR / camera,
        )
        rgb_dir.mkdir(parents=True)
        depth_dir.mkdir(parents=True)
        for index in range(len(times)):
            colour = np.full((HEIGHT, WIDTH, 3), index * 10 % 256, np.uint8)
            cv2.imwrite(str(rgb_dir / layout.frame_file(index)), colour)
            valid = rng.random((HEIGHT, WIDTH)) < data.depth_valid_fraction
            depth = np.where(valid, 800 + index, 0).astype(np.uint16)
            cv2.imwrite(str(depth_dir / layout.frame_file(index)), depth)
        (processed / layout.TIMESTAMPS_DIR).mkdir(exist_ok=True)
        np.save(processed / layout.TIMESTAMPS_DIR / f"{camera}.npy", times)
    np.savez(processed / layout.LOWDIM_FILE, **data.lowdim)  # type: ignore[arg-type]
    (processed / layout.CAMERAS_FILE).write_text(json.dumps({c: {} for c in data.camera_ns}))
    metadata = {"source_manifest_sha256": sha256_file(raw / layout.MANIFEST_FILE), **data.metadata}
    (processed / layout.METADATA_FILE).write_text(json.dumps(metadata, indent=2))
    write_manifest(processed)


def write_episode(root: Path, data: EpisodeData | None = None) -> EpisodePaths:
    data = data or episode_data()
    paths = EpisodePaths(root / "raw" / "pick_cube" / "0000",
                         root / "processed" / "pick_cube" / "0000")  # fmt: skip
    _write_raw(paths.raw, data)
    paths.processed.mkdir(parents=True)
    _write_processed(paths.processed, data, paths.raw)
    return paths
