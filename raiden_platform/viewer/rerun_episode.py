"""A processed episode in Rerun (`raiden view`).

Two timelines: `frame` (the synchronised grid's row) and `capture_time` (when each camera
really took its frame, or the grid time for the robot). Entities:

    world                              the left arm's base, Z up
    world/cameras/<camera>             pinhole from cameras.json (and its pose, where known)
    world/cameras/<camera>/rgb         the colour frames (PNG bytes, not decoded)
    world/cameras/<camera>/depth       metric depth, uint16 millimetres (meter = 1000)
    world/end_effectors/<side>         end-effector pose per frame   } where lowdim.npz has
    world/trajectories/<side>          the whole path, as a line     } ee_pose_<side>
    robot/joints/<name>, robot/commanded/<name>    the 14 joint and gripper series
    sync/<camera>                      frame time - grid time, ms

Poses come from the kinematics layout when present: `ee_pose_<side>` (N,4,4) in each arm's
base, `T_left_from_right` (4,4) to put the right arm in the left's frame, and
`extrinsics/<camera>.npy` (N,4,4) camera -> left arm base; without them no pose is drawn.
Pure: reads files, imports no database.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout

EE_POSE_PREFIX = "ee_pose_"
EE_POSE_CMD_PREFIX = "ee_pose_cmd_"
LEFT_FROM_RIGHT = "T_left_from_right"
EXTRINSICS_DIR = "extrinsics"
ARM = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "gripper")


def joint_entity_names(columns: int) -> list[str]:
    if columns == 14:
        return [f"{side}_{name}" for side in ("left", "right") for name in ARM]
    return list(ARM) if columns == 7 else [f"column_{i}" for i in range(columns)]


def _times(ns: npt.NDArray[np.int64]) -> npt.NDArray[np.datetime64]:
    return ns.astype("datetime64[ns]")


def _cameras(processed: Path) -> dict[str, dict[str, Any]]:
    path = processed / layout.CAMERAS_FILE
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    entries = data.get("cameras", []) if isinstance(data, dict) else []
    return {c["name"]: c for c in entries if isinstance(c, dict) and "name" in c}


def _matrix4(value: Any) -> npt.NDArray[np.float64] | None:
    """The first 4x4 numeric matrix in a cameras.json extrinsics entry (its format is the
    kinematics layout's; any nesting is accepted)."""
    try:
        array = np.asarray(value, dtype=np.float64)
        if array.shape == (4, 4) and np.isfinite(array).all():
            return array
    except (TypeError, ValueError):
        pass
    if isinstance(value, dict):
        for item in value.values():
            if (found := _matrix4(item)) is not None:
                return found
    return None


class EpisodeLogger:
    """Logs one processed episode into a Rerun recording, counting rows per entity."""

    def __init__(self, rr: Any, recording: Any, processed: Path) -> None:
        self.rr = rr
        self.recording = recording
        self.processed = processed
        self.rows: Counter[str] = Counter()
        with np.load(processed / layout.LOWDIM_FILE, allow_pickle=False) as lowdim:
            self.lowdim = {key: lowdim[key] for key in lowdim.files}
        self.grid = self.lowdim[layout.GRID_KEY].astype(np.int64)
        self.frames = len(self.grid)

    def _columns(self, entity: str, times_ns: npt.NDArray[np.int64], columns: Any) -> None:
        rr = self.rr
        indexes = [rr.TimeColumn("frame", sequence=np.arange(len(times_ns))),
                   rr.TimeColumn("capture_time", timestamp=_times(times_ns))]  # fmt: skip
        rr.send_columns(entity, indexes=indexes, columns=columns, recording=self.recording)
        self.rows[entity] += len(times_ns)

    def _static(self, entity: str, archetype: Any) -> None:
        self.rr.log(entity, archetype, static=True, recording=self.recording)
        self.rows[entity] += 1

    def log_all(self) -> Counter[str]:
        rr = self.rr
        self._static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        self.log_joints()
        cameras = _cameras(self.processed)
        for name in self.lowdim_cameras(cameras):
            self.log_camera(name, cameras.get(name, {}))
        self.log_end_effectors()
        return self.rows

    def lowdim_cameras(self, cameras: dict[str, dict[str, Any]]) -> list[str]:
        rgb = self.processed / layout.RGB_DIR
        on_disk = sorted(p.name for p in rgb.iterdir() if p.is_dir()) if rgb.is_dir() else []
        return [name for name in on_disk if "/" not in name and not name.startswith(".")]

    def log_joints(self) -> None:
        rr = self.rr
        for key, group in ((layout.JOINTS_KEY, "joints"), (layout.JOINTS_CMD_KEY, "commanded")):
            values = self.lowdim.get(key)
            if values is None or values.ndim != 2 or len(values) != self.frames:
                continue
            for column, name in enumerate(joint_entity_names(values.shape[1])):
                series = values[:, column].astype(np.float64)
                self._columns(
                    f"robot/{group}/{name}", self.grid, rr.Scalars.columns(scalars=series)
                )

    def log_camera(self, name: str, entry: dict[str, Any]) -> None:
        rr = self.rr
        entity = f"world/cameras/{name}"
        if "K" in entry and "width" in entry and "height" in entry:
            self._static(entity, rr.Pinhole(image_from_camera=np.asarray(entry["K"], np.float64),
                                            resolution=[entry["width"], entry["height"]],
                                            camera_xyz=rr.ViewCoordinates.RDF))  # fmt: skip
        self.log_camera_pose(name, entity, entry)
        times_path = self.processed / layout.TIMESTAMPS_DIR / f"{name}.npy"
        captured = np.load(times_path) if times_path.is_file() else self.grid
        error = self.lowdim.get(layout.SYNC_ERROR_PREFIX + name)
        if error is not None and len(error) == self.frames:
            series = error.astype(np.float64) / 1e6
            self._columns(f"sync/{name}", self.grid, rr.Scalars.columns(scalars=series))
        for frame in range(self.frames):
            when = int(captured[frame]) if frame < len(captured) else -1
            if when < 0:
                continue  # no frame from this camera in this slot (the FLAG policy)
            rr.set_time("frame", sequence=frame, recording=self.recording)
            rr.set_time("capture_time", timestamp=np.datetime64(when, "ns"),
                        recording=self.recording)  # fmt: skip
            png = self.processed / layout.RGB_DIR / name / layout.frame_file(frame)
            if png.is_file():
                rr.log(f"{entity}/rgb", rr.EncodedImage(path=png), recording=self.recording)
                self.rows[f"{entity}/rgb"] += 1
            depth_png = self.processed / layout.DEPTH_DIR / name / layout.frame_file(frame)
            if depth_png.is_file():
                depth = cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED)
                if depth is not None and depth.dtype == np.uint16:
                    rr.log(f"{entity}/depth", rr.DepthImage(depth, meter=1000.0),
                           recording=self.recording)  # fmt: skip
                    self.rows[f"{entity}/depth"] += 1

    def log_camera_pose(self, name: str, entity: str, entry: dict[str, Any]) -> None:
        rr = self.rr
        per_frame = self.processed / EXTRINSICS_DIR / f"{name}.npy"
        if per_frame.is_file():
            poses = np.load(per_frame)
            if poses.shape == (self.frames, 4, 4):
                self._transforms(entity, poses)
                return
        static = _matrix4(entry.get("extrinsics")) if "extrinsics" in entry else None
        if static is not None:
            self._static(entity, rr.Transform3D(translation=static[:3, 3], mat3x3=static[:3, :3]))

    def _transforms(self, entity: str, poses: npt.NDArray[np.float64]) -> None:
        columns = self.rr.Transform3D.columns(translation=poses[:, :3, 3], mat3x3=poses[:, :3, :3])
        self._columns(entity, self.grid, columns)

    def log_end_effectors(self) -> None:
        rr = self.rr
        left_from_right = self.lowdim.get(LEFT_FROM_RIGHT)
        for key, poses in sorted(self.lowdim.items()):
            if not key.startswith(EE_POSE_PREFIX) or key.startswith(EE_POSE_CMD_PREFIX):
                continue
            if poses.shape != (self.frames, 4, 4):
                continue
            side = key.removeprefix(EE_POSE_PREFIX)
            if side == "right" and left_from_right is not None and left_from_right.shape == (4, 4):
                poses = left_from_right @ poses
            self._transforms(f"world/end_effectors/{side}", poses)
            path = poses[:, :3, 3]
            self._static(f"world/trajectories/{side}", rr.LineStrips3D([path]))


def log_episode(rr: Any, recording: Any, processed: Path) -> Counter[str]:
    """Log `processed` into `recording`; the rows logged per entity path."""
    return EpisodeLogger(rr, recording, processed).log_all()
