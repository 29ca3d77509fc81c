"""The features of an export (LeRobot's `info.json` "features"), from a processed episode.

Adding a feature: a lowdim.npz array becomes a column by one `LowdimFeature` in
`LOWDIM_FEATURES` (the end-effector poses kinematics writes are two); it is exported when the
episode has that array, and its stats are computed like every column's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from raiden_platform.conversion import layout
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import ProcessedEpisode

STATE = "observation.state"
ACTION = "action"
FILLED = "observation.filled"
IMAGE_PREFIX = "observation.images."
CAPTURE_PREFIX = "observation.capture_time_ns."
SYNC_PREFIX = "observation.sync_error_ns."
DEPTH_SUFFIX = "_depth"
# Added by LeRobot to every dataset (lerobot.utils.constants.DEFAULT_FEATURES).
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
RELEASE_COLUMNS = ("episode_index", "index", "task_index")  # set when episodes are combined


@dataclass(frozen=True)
class LowdimFeature:
    """A float32 column from a lowdim.npz array of shape (frames, n)."""

    key: str  # the feature name in the dataset
    array: str  # the lowdim.npz key
    names: tuple[str, ...] = ()  # one per column; default `<array>_<i>`


#: The end-effector poses kinematics writes (upstream's 26-D layout: per follower the grasp
#: site's position, its rotation matrix row-major and the gripper), measured and commanded.
EE_POSE = "observation.ee_pose"
EE_POSE_ACTION = "action.ee_pose"
POSE_FIELDS = ("x", "y", "z", *(f"r{i}{j}" for i in range(3) for j in range(3)), "gripper")
LOWDIM_FEATURES: tuple[LowdimFeature, ...] = (
    LowdimFeature(EE_POSE, "actual_poses"),
    LowdimFeature(EE_POSE_ACTION, "action"),
)


def image_key(camera: str) -> str:
    return IMAGE_PREFIX + camera


def depth_key(camera: str) -> str:
    return IMAGE_PREFIX + camera + DEPTH_SUFFIX


def _pose_names(episode: ProcessedEpisode) -> tuple[str, ...]:
    """`<follower>.x` ... `<follower>.gripper`, 13 per follower in the joints' order."""
    followers = dict.fromkeys(name.rpartition(".")[0] for name in episode.joint_names)
    return tuple(f"{follower}.{field}" for follower in followers for field in POSE_FIELDS)


def lowdim_features(episode: ProcessedEpisode) -> list[LowdimFeature]:
    names = tuple(episode.joint_names)
    found = [
        LowdimFeature(STATE, layout.JOINTS_KEY, names),
        LowdimFeature(ACTION, layout.JOINTS_CMD_KEY, names),
    ]
    poses = _pose_names(episode)
    for feature in LOWDIM_FEATURES:
        array = episode.lowdim.get(feature.array)
        # Per-frame arrays only (one row per grid frame), not per-episode constants.
        if array is not None and array.ndim >= 1 and len(array) == episode.frames:
            found.append(LowdimFeature(feature.key, feature.array, feature.names or poses))
    return found


def _vector(feature: LowdimFeature, episode: ProcessedEpisode) -> dict[str, Any]:
    width = int(np.asarray(episode.lowdim[feature.array]).reshape(episode.frames, -1).shape[1])
    names = (
        list(feature.names)
        if len(feature.names) == width
        else [f"{feature.array}_{i}" for i in range(width)]
    )
    return {"dtype": "float32", "shape": [width], "names": names}


def video_streams(episode: ProcessedEpisode, options: ExportOptions) -> list[tuple[str, str, bool]]:
    """(feature key, camera, is depth) of every video of the export."""
    streams = []
    for camera in episode.cameras:
        streams.append((image_key(camera.name), camera.name, False))
        if camera.has_depth and options.depth:
            streams.append((depth_key(camera.name), camera.name, True))
    return streams


def episode_features(episode: ProcessedEpisode, options: ExportOptions) -> dict[str, Any]:
    """Every feature but the videos' `info` (filled from the encoded streams)."""
    features: dict[str, Any] = {f.key: _vector(f, episode) for f in lowdim_features(episode)}
    sizes = {c.name: c for c in episode.cameras}
    for key, camera, is_depth in video_streams(episode, options):
        info = sizes[camera]
        channels = 1 if is_depth else 3
        features[key] = {
            "dtype": "video",
            "shape": [info.height, info.width, channels],
            "names": ["height", "width", "channels"],
        }
    for each in episode.cameras:
        features[CAPTURE_PREFIX + each.name] = {"dtype": "int64", "shape": [1], "names": None}
        features[SYNC_PREFIX + each.name] = {"dtype": "int64", "shape": [1], "names": None}
    features[FILLED] = {"dtype": "bool", "shape": [1], "names": None}
    return {**features, **DEFAULT_FEATURES}
