"""The raw layout `raiden record` writes is the seed recorder's (upstream-spec §2.4-2.5), read
here by a reader written from that spec alone; and raw episodes of the layout before it
(metadata_version 1) still convert, to the same output."""

from __future__ import annotations

import json
import shutil
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from raiden_platform.conversion.pipeline import convert_episode
from tests.fixtures.episodes import RecordedEpisodes

# --- a reader of upstream's raw episode, from upstream-spec §2.4-2.5 only -----------------

#: §2.4: key -> the JSON types it may have (bool is not an int here, as in upstream's dataclass).
SEED_METADATA: dict[str, tuple[type, ...]] = {
    "task_name": (str,), "task_instruction": (str,), "timestamp": (str,),
    "duration_s": (float, int), "robot_frames": (int,), "robot_hz": (float, int),
    "cameras": (list,), "camera_fps": (int,), "control": (str,), "complete": (bool,),
    "converted": (bool,), "camera_start_times_ns": (dict,),
}  # fmt: skip
ARM_OBS = {"joint_pos": 6, "joint_vel": 6, "joint_eff": 6}
GRIPPER_OBS = {"gripper_pos": 1, "gripper_vel": 1, "gripper_eff": 1}


def _is(value: Any, types: tuple[type, ...]) -> bool:
    return isinstance(value, types) and not (isinstance(value, bool) and bool not in types)


def read_seed_episode(directory: Path) -> list[str]:
    """Every way the episode differs from what upstream's tools read (empty: none)."""
    problems = []
    metadata = json.loads((directory / "metadata.json").read_text())
    for key, types in SEED_METADATA.items():
        if key not in metadata:
            problems.append(f"metadata.json: no {key}")
        elif not _is(metadata[key], types):
            problems.append(f"metadata.json: {key} is {type(metadata[key]).__name__}")
    datetime.fromisoformat(metadata["timestamp"])
    if metadata.get("control") not in ("leader", "spacemouse"):
        problems.append(f"metadata.json: control {metadata.get('control')!r}")
    cameras = metadata.get("cameras", [])
    for name, value in metadata.get("camera_start_times_ns", {}).items():
        if name not in cameras or not _is(value, (int,)):
            problems.append(f"camera_start_times_ns[{name}] = {value!r}")
    for name, value in metadata.get("realsense_clock_offsets", {}).items():
        if name not in cameras or not _is(value, (int,)):
            problems.append(f"realsense_clock_offsets[{name}] = {value!r}")
    for camera in cameras:
        if not list((directory / "cameras").glob(f"{camera}.*")):
            problems.append(f"cameras/: no recording of {camera}")
    with np.load(directory / "robot_data.npz", allow_pickle=False) as robot:
        arrays = {key: robot[key] for key in robot.files}
    times = arrays.get("timestamps")
    if times is None or times.dtype != np.int64 or times.ndim != 1:
        return [*problems, "robot_data.npz: timestamps is not int64 (N,)"]
    n = len(times)
    if n != metadata.get("robot_frames"):
        problems.append(f"robot_frames {metadata.get('robot_frames')} but {n} timestamps")
    expected: dict[str, tuple[tuple[int, ...], Any]] = {}
    for side in ("l", "r"):
        if f"follower_{side}_joint_pos" not in arrays:
            continue
        for obs, width in ARM_OBS.items():
            expected[f"leader_{side}_{obs}"] = ((n, width), np.float64)
            expected[f"follower_{side}_{obs}"] = ((n, width), np.float64)
        for obs, width in GRIPPER_OBS.items():
            expected[f"follower_{side}_{obs}"] = ((n, width), np.float64)
        expected[f"follower_{side}_joint_pos_7d"] = ((n, 7), np.float32)
        expected[f"follower_{side}_joint_cmd"] = ((n, 7), np.float32)
    if not expected:
        problems.append("robot_data.npz: no follower_l_* or follower_r_* arrays")
    for key, (shape, dtype) in expected.items():
        if key not in arrays:
            problems.append(f"robot_data.npz: no {key}")
        elif arrays[key].shape != shape or arrays[key].dtype != dtype:
            problems.append(f"robot_data.npz: {key} is {arrays[key].dtype} {arrays[key].shape}, "
                            f"not {np.dtype(dtype)} {shape}")  # fmt: skip
    for side in ("l", "r"):
        seven = arrays.get(f"follower_{side}_joint_pos_7d")
        if seven is not None:  # joint_pos ‖ gripper_pos, as measured
            joined = np.concatenate([arrays[f"follower_{side}_joint_pos"],
                                     arrays[f"follower_{side}_gripper_pos"]], axis=1)  # fmt: skip
            if not np.allclose(seven, joined.astype(np.float32)):
                problems.append(f"follower_{side}_joint_pos_7d is not joint_pos ‖ gripper_pos")
    return problems


def test_a_recorded_episode_reads_as_the_seed_recorders(fixture_episodes: RecordedEpisodes) -> None:
    for raw in fixture_episodes.raw_dirs:
        assert read_seed_episode(raw) == []
    metadata = json.loads((fixture_episodes.raw_dirs[0] / "metadata.json").read_text())
    assert metadata["metadata_version"] == 2 and "camera_fps_by_camera" not in metadata


def test_the_seed_reader_sees_a_renamed_or_retyped_field(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = tmp_path / "ep"
    shutil.copytree(fixture_episodes.raw_dirs[0], raw)
    metadata = json.loads((raw / "metadata.json").read_text())
    metadata["camera_fps"] = {name: 30 for name in metadata["cameras"]}  # version 1's type
    (raw / "metadata.json").write_text(json.dumps(metadata))
    with np.load(raw / "robot_data.npz") as robot:
        arrays = {key: robot[key] for key in robot.files}
    arrays["follower_left_joint_cmd"] = arrays.pop("follower_l_joint_cmd")  # version 1's name
    arrays["follower_r_joint_pos_7d"] = arrays["follower_r_joint_pos_7d"].astype(np.float64)
    np.savez(raw / "robot_data.npz", **arrays)
    assert read_seed_episode(raw) == [
        "metadata.json: camera_fps is dict",
        "robot_data.npz: no follower_l_joint_cmd",
        "robot_data.npz: follower_r_joint_pos_7d is float64 (50, 7), not float32 (50, 7)".replace(
            "50", str(len(arrays["timestamps"]))
        ),
    ]


def as_version_1(raw: Path, target: Path) -> Path:
    """The episode as the recorder before metadata_version 2 wrote it: robot keys named after
    the rig's arms, camera_fps per camera, none of the seed fields it lacked."""
    shutil.copytree(raw, target)
    metadata = json.loads((target / "metadata.json").read_text())
    names = {f"{a['role']}_{a['side'][0]}": a["name"] for a in metadata["rig_config"]["arms"]}
    rates = metadata.pop("camera_fps_by_camera", None) or {
        c: metadata["camera_fps"] for c in metadata["cameras"]}  # fmt: skip
    for key in ("converted", "realsense_clock_offsets"):
        metadata.pop(key)
    metadata |= {"camera_fps": rates, "metadata_version": 1}
    (target / "metadata.json").write_text(json.dumps(metadata))
    with np.load(target / "robot_data.npz") as robot:
        arrays = {key: robot[key] for key in robot.files}
    renamed = {}
    for key, value in arrays.items():
        prefix = next((p for p in names if key.startswith(p + "_")), None)
        renamed[names[prefix] + key[len(prefix) :] if prefix else key] = value
    assert f"{names['follower_l']}_joint_pos_7d" in renamed
    np.savez(target / "robot_data.npz", **renamed)
    import hashlib

    manifest = json.loads((target / "manifest.json").read_text())
    for entry in manifest["files"]:
        if entry["path"] in ("metadata.json", "robot_data.npz"):
            content = (target / entry["path"]).read_bytes()
            entry["bytes"], entry["sha256"] = len(content), hashlib.sha256(content).hexdigest()
    (target / "manifest.json").write_text(json.dumps(manifest))
    return target


def test_a_version_1_episode_converts_to_the_same_output(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = fixture_episodes.raw_dirs[0]
    old = as_version_1(raw, tmp_path / "raw" / "pick_cube" / "0000")
    new = convert_episode(raw, tmp_path / "new")
    before = convert_episode(old, tmp_path / "old")
    assert before.frames == new.frames
    arms = json.loads((raw / "metadata.json").read_text())["rig_config"]["arms"]
    follower = next(a["name"] for a in arms if a["role"] == "follower")
    with (
        np.load(tmp_path / "new" / "lowdim.npz") as a,
        np.load(tmp_path / "old" / "lowdim.npz") as b,
    ):
        assert sorted(a.files) == sorted(b.files)
        assert f"{follower}_joint_pos" in a.files  # processed keys stay the arms' names
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key
