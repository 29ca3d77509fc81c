"""The raw episode on disk: where its files live, its metadata, and its manifest.

    <data_dir>/raw/<task>/<NNNN>/
        metadata.json        what was recorded, by whom, on which rig, with which clocks
        robot_data.npz       joint samples at 100 Hz (consolidated at stop)
        robot_chunks/        joint samples streamed during the episode (removed at commit)
        cameras/<name>.<ext> each camera's native recording (.svo2, .db3, .bag)
        manifest.json        sha256 and size of every file; written last: the commit marker

An episode without a manifest, or with `complete: false` in it, is incomplete: recovery moves it
to <data_dir>/quarantine/. Pure: no database, no devices.
"""

from __future__ import annotations

import re
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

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
METADATA_VERSION = 1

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


class RawMetadata(_Model):
    """metadata.json. The seed recorder's fields first, then what this platform adds."""

    task_name: str
    task_instruction: str
    timestamp: str  # ISO 8601 UTC, at the end of recording
    duration_s: float
    robot_frames: int
    robot_hz: float
    cameras: list[str]
    camera_fps: dict[str, int]
    control: str = "leader"
    complete: bool
    camera_start_times_ns: dict[str, int] = Field(default_factory=dict)
    # --- added by raiden-platform ---
    metadata_version: int = METADATA_VERSION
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
    grab_errors: dict[str, int] = Field(default_factory=dict)
    robot_loop: LoopTiming | None = None
    stop_reason: str = "stopped"
    software_version: str
    rig_config: dict[str, Any] = Field(default_factory=dict)
    camera_config: dict[str, Any] = Field(default_factory=dict)
    #: The latest calibration result when the session started (its file is copied alongside).
    calibration: dict[str, Any] | None = None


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
