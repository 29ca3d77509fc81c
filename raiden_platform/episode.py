"""The raw episode on disk: where its files live, its metadata, and its manifest.

    <data_dir>/raw/<task>/<NNNN>/
        metadata.json        what was recorded, by whom, on which rig, with which clocks
        robot_data.npz       joint samples at 100 Hz (consolidated at stop)
        robot_chunks/        joint samples streamed during the episode (removed at commit)
        cameras/<name>.<ext> each camera's native recording (.svo2, .db3, .bag)
        manifest.json        sha256 and size of every file; written last: the commit marker

An episode without a manifest, or with `complete: false` in it, is incomplete: recovery moves it
to <data_dir>/quarantine/. An episode recorded by the upstream toolkit and imported has, in
its place, only `upstream.json` (where its files are) and `manifest.json` (their sha256, taken
at import): its own files stay where they are, unchanged (`upstream_episode`).

`robot_data.npz` and `metadata.json` follow the seed recorder's names and types (version 2;
upstream-spec §2.4-2.5): keys `<role>_<l|r>_<obs>` (`follower_l_joint_pos_7d`), `camera_fps`
one int. Version 1 (before 2026-12-17) named keys after the rig's arms and kept `camera_fps`
per camera; both load into the same model. Pure: no database, no devices.
"""

from __future__ import annotations

import re
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from raiden_platform.errors import InvalidNameError

RAW_DIR = "raw"
PROCESSED_DIR = "processed"
QUARANTINE_DIR = "quarantine"
METADATA_FILE = "metadata.json"
ROBOT_DATA_FILE = "robot_data.npz"
ROBOT_CHUNKS_DIR = "robot_chunks"
CAMERAS_DIR = "cameras"
MANIFEST_FILE = "manifest.json"
CALIBRATION_FILE = "calibration_results.json"
LOCK_FILE = ".raiden-record.lock"
IMPORT_RECORD_FILE = "upstream.json"
#: 1: robot keys named after the rig's arms, camera_fps per camera. 2: the seed recorder's names.
METADATA_VERSION = 2
SEED_SIDES = {"left": "l", "right": "r"}
#: The YAM's joint limits (rad), for arms whose recording does not state them (upstream's).
YAM_JOINT_LOWER_RAD = (-2.6, -0.1, -0.1, -1.6, -1.6, -2.1)
YAM_JOINT_UPPER_RAD = (2.6, 3.6, 3.6, 1.6, 1.6, 2.1)

_SLUG = re.compile(r"[A-Za-z0-9_-]{1,64}")
_INDEX_DIR = re.compile(r"\d{4,}")


def _inside(data_dir: Path, *parts: str) -> Path:
    """Join and make sure the result stays inside the data dir (no `..`, no absolute parts)."""
    root = data_dir.resolve()
    path = root.joinpath(*parts).resolve()
    if path != root and root not in path.parents:
        raise InvalidNameError(f"path {'/'.join(parts)!r} would leave the data dir {root}")
    return path


def task_dir(data_dir: Path, task: str, area: str = RAW_DIR) -> Path:
    if not _SLUG.fullmatch(task):
        raise InvalidNameError(f"invalid task name {task!r}: use 1-64 letters, digits, _ or -")
    return _inside(data_dir, area, task)


def episode_dir(data_dir: Path, task: str, index: int, area: str = RAW_DIR) -> Path:
    if index < 0:
        raise ValueError(f"episode index must be >= 0, got {index}")
    return task_dir(data_dir, task, area) / f"{index:04d}"


def existing_indices(data_dir: Path, task: str, area: str = RAW_DIR) -> list[int]:
    directory = task_dir(data_dir, task, area)
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir()
                  if p.is_dir() and _INDEX_DIR.fullmatch(p.name))  # fmt: skip


def relative_to_data(data_dir: Path, path: Path) -> str:
    return path.resolve().relative_to(data_dir.resolve()).as_posix()


def robot_key_prefix(role: str, side: str) -> str:
    """The seed recorder's name for an arm in robot_data.npz: `follower_l`, `leader_r`."""
    return f"{role}_{SEED_SIDES[side]}"


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow")


class LoopTiming(_Model):
    rate_hz: float
    samples: int
    period_p50_ms: float
    period_p99_ms: float
    period_max_ms: float
    missed_deadlines: int
    scheduling: str = "SCHED_OTHER"
    #: CPU seconds a hypervisor took from the machine's virtual CPUs during the episode (Linux
    #: steal time): a loop on a CPU the host holds cannot keep its deadline.
    host_steal_s: float | None = None
    #: Samples stamped 1 ns after the previous because the clock reading stepped back.
    clock_steps_back: int = 0
    largest_step_back_ms: float = 0.0
    #: Ticks with no sample: no arm had feedback newer than the previous sample's (every
    #: bus stalled); the time they span is a gap in the robot data.
    stalled_ticks: int = 0
    #: Per arm: samples that recorded its latest observation under a newer stamp (its
    #: feedback lagged the others'), and samples clamped to the oldest observation it kept.
    held_samples: dict[str, int] = Field(default_factory=dict)
    clamped_samples: dict[str, int] = Field(default_factory=dict)


class RawMetadata(_Model):
    """metadata.json. The seed recorder's fields first, then what this platform adds."""

    task_name: str
    task_instruction: str
    timestamp: str  # ISO 8601 UTC, at the end of recording
    duration_s: float
    robot_frames: int
    robot_hz: float
    cameras: list[str]
    camera_fps: int
    control: str = "leader"
    complete: bool
    converted: bool = False  # upstream's converter sets it; this platform never does
    camera_start_times_ns: dict[str, int] = Field(default_factory=dict)
    #: host - camera clock (ns) at the first sample, for cameras with their own clock.
    realsense_clock_offsets: dict[str, int] = Field(default_factory=dict)
    # --- added by raiden-platform ---
    metadata_version: int = METADATA_VERSION
    #: Each camera's rate, written when the rates differ (camera_fps is then the reference's).
    camera_fps_by_camera: dict[str, int] = Field(default_factory=dict)
    episode_id: uuid.UUID
    episode_index: int
    teacher: str
    rig: str
    verdict: str = "pending"
    reference_camera: str
    started_at: datetime
    ended_at: datetime
    clock_offset_samples: dict[str, list[tuple[int, int]]] = Field(default_factory=dict)
    camera_frames: dict[str, int] = Field(default_factory=dict)
    #: Each camera's first and last recorded frame, on its own clock (from 2026-12-18).
    camera_frame_span_ns: dict[str, tuple[int, int]] = Field(default_factory=dict)
    grab_errors: dict[str, int] = Field(default_factory=dict)
    robot_loop: LoopTiming | None = None
    stop_reason: str = "stopped"
    software_version: str
    rig_config: dict[str, Any] = Field(default_factory=dict)
    camera_config: dict[str, Any] = Field(default_factory=dict)
    #: The latest calibration result when the session started (its file is copied alongside).
    calibration: dict[str, Any] | None = None

    @model_validator(mode="before")
    @classmethod
    def _upgrade(cls, data: Any) -> Any:
        """Version 1 kept camera_fps per camera: now camera_fps_by_camera, and camera_fps the
        reference camera's (the seed's one int)."""
        if isinstance(data, dict) and isinstance(data.get("camera_fps"), dict):
            rates = {str(k): v for k, v in data["camera_fps"].items()}
            reference = data.get("reference_camera")
            fps = rates.get(reference) if reference in rates else next(iter(rates.values()), 30)
            data = {**data, "camera_fps": fps,
                    "camera_fps_by_camera": data.get("camera_fps_by_camera") or rates}  # fmt: skip
            data.setdefault("metadata_version", 1)
        return data

    def fps(self, camera: str) -> int:
        return self.camera_fps_by_camera.get(camera, self.camera_fps)

    def robot_key_prefixes(self) -> dict[str, str]:
        """robot_data.npz key prefix -> arm name. Version 1 named keys after the arms."""
        if self.metadata_version < 2:
            return {}
        return {
            robot_key_prefix(arm["role"], arm["side"]): arm["name"]
            for arm in self.rig_config.get("arms", [])
            if isinstance(arm, dict) and arm.get("side") in SEED_SIDES and "name" in arm
        }


def seed_camera_fields(rates: dict[str, int], reference: str) -> dict[str, Any]:
    """metadata.json's camera_fps (one int, as the seed writes), plus the per-camera map under
    its own name when the rates differ."""
    fps = rates.get(reference, next(iter(rates.values()), 30))
    return {"camera_fps": fps, **({"camera_fps_by_camera": rates} if len(set(rates.values())) > 1
                                  else {})}  # fmt: skip


class ManifestEntry(BaseModel):
    path: str  # relative to the episode dir, posix
    bytes: int
    sha256: str


class Manifest(BaseModel):
    episode_id: uuid.UUID
    complete: bool
    created_at: datetime
    files: list[ManifestEntry]

    def entry(self, relative_path: str) -> ManifestEntry | None:
        return next((e for e in self.files if e.path == relative_path), None)
