"""The one adapter between an episode recorded by the upstream toolkit (TRI-ML/raiden) and what
this platform's conversion reads. Pure: no database, no devices.

An imported episode keeps its files where upstream wrote them, unchanged:

    <source>/metadata.json, robot_data.npz, cameras/<name>.svo2|.bag|.db3   (upstream's)
    <data_dir>/raw/<task>/<NNNN>/upstream.json    where <source> is, and what the import decided
    <data_dir>/raw/<task>/<NNNN>/manifest.json    sha256 and size of every source file, at import

(<source> may be that same directory.) Upstream's metadata is read as it is (upstream-spec
§2.4): `camera_fps` one int, one `realsense_clock_offsets` value per RealSense camera
(host - camera clock when its first frame came), `camera_start_times_ns`, and no episode id,
teacher, rig, reference camera or manifest. `to_raw_metadata` turns it, with the import
record, into the platform's `RawMetadata`, so the rest of conversion has no special cases.
"""

from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from raiden_platform.episode import (
    IMPORT_RECORD_FILE,
    SEED_SIDES,
    YAM_JOINT_LOWER_RAD,
    YAM_JOINT_UPPER_RAD,
    RawMetadata,
)

#: Upstream's converter order (§3.3): ZED recordings by name, then RealSense bags by name.
CAMERA_SUFFIX_ORDER = (".svo2", ".svo", ".bag", ".db3")
#: Cameras upstream's converter turns by 180 degrees, by name (its _FLIP_CAMERAS).
FLIPPED_CAMERAS = frozenset({"right_wrist_camera"})
#: Upstream's test for an absolute (epoch) timestamp: after 2020-01-01 in ns.
EPOCH_2020_NS = 1_577_836_800_000_000_000
SOFTWARE = "upstream (TRI-ML/raiden)"


class UpstreamMetadata(BaseModel):
    """Upstream's metadata.json (§2.4), as its recorder writes it."""

    model_config = ConfigDict(extra="allow")

    task_name: str
    task_instruction: str = ""
    timestamp: str
    duration_s: float
    robot_frames: int
    robot_hz: float
    cameras: list[str]
    camera_fps: int = 30
    control: str = "leader"
    complete: bool = True
    converted: bool = False
    camera_start_times_ns: dict[str, int] = Field(default_factory=dict)
    realsense_clock_offsets: dict[str, int] = Field(default_factory=dict)


class ImportRecord(BaseModel):
    """upstream.json: where an imported episode's files are and what the import decided."""

    model_config = ConfigDict(extra="forbid")

    source_dir: str  # absolute, or "." when the upstream episode is this directory
    episode_id: uuid.UUID
    task: str
    episode_index: int
    teacher: str
    rig: str
    verdict: str = "pending"
    #: From upstream's database (tasks.json) when it was read, else metadata.json's.
    task_instruction: str | None = None
    #: Named at import; None: upstream's own rule picks it at conversion (`choose_reference`).
    reference_camera: str | None = None
    imported_at: datetime
    #: Why the episode cannot be converted, found at import (its state is then `failed`).
    problem: str | None = None
    #: mtime_ns of every source file at import: a re-import hashes only files that moved.
    mtimes_ns: dict[str, int] = Field(default_factory=dict)

    def source(self, record_dir: Path) -> Path:
        return record_dir if self.source_dir == "." else Path(self.source_dir)


def read_import_record(record_dir: Path) -> ImportRecord | None:
    """The import record in `record_dir`, or None for an episode of this platform's own.
    Raises ValueError (a pydantic ValidationError) for a damaged record."""
    path = record_dir / IMPORT_RECORD_FILE
    if not path.is_file():
        return None
    return ImportRecord.model_validate_json(path.read_bytes())


def raw_files_dir(raw_dir: Path) -> Path:
    """Where a raw episode's own files are: its directory, or an imported episode's source."""
    try:
        record = read_import_record(raw_dir)
    except (OSError, ValueError):
        return raw_dir
    return raw_dir if record is None else record.source(raw_dir)


def parse_upstream_metadata(path: Path) -> UpstreamMetadata:
    """Upstream's metadata.json; ValueError with one line saying what is wrong."""
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise ValueError(f"not valid JSON ({exc})") from exc
    try:
        return UpstreamMetadata.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(p) for p in error["loc"]) or "(top level)"
        raise ValueError(f"invalid upstream metadata: field {where}: {error['msg']}") from None


def camera_order(cameras: list[str], file_names: list[str]) -> list[str]:
    """The metadata's cameras in upstream's converter order: .svo2 by name, then .bag, .db3."""
    suffix = {Path(n).stem: Path(n).suffix for n in file_names}
    rank = {s: i for i, s in enumerate(CAMERA_SUFFIX_ORDER)}
    return sorted(cameras, key=lambda c: (rank.get(suffix.get(c, ""), len(rank)), c))


def choose_reference(order: list[str], first_host_ns: dict[str, int | None]) -> str:
    """Upstream's rule (§3.3): the first camera, in converter order, whose timestamps are
    absolute (after 2020, once on host time); else the first camera."""
    for camera in order:
        first = first_host_ns.get(camera)
        if first is not None and first > EPOCH_2020_NS:
            return camera
    return order[0]


def parse_upstream_time(value: str) -> datetime | None:
    """Upstream writes local time without a zone; it is taken as UTC (the zone is recorded
    nowhere)."""
    try:
        parsed = datetime.fromisoformat(value)
    except ValueError:
        return None
    return parsed if parsed.tzinfo else parsed.replace(tzinfo=UTC)


def _arms(robot_keys: list[str]) -> list[dict[str, Any]]:
    """The arms robot_data.npz holds (`follower_l_joint_pos`, ...), named as this platform's
    rigs name them (`follower_left`), with the YAM's joint limits."""
    arms = []
    for role in ("leader", "follower"):
        for side, letter in SEED_SIDES.items():
            prefix = f"{role}_{letter}_"
            if any(key.startswith(prefix) for key in robot_keys):
                arms.append({"name": f"{role}_{side}", "role": role, "side": side,
                             "joint_lower_rad": list(YAM_JOINT_LOWER_RAD),
                             "joint_upper_rad": list(YAM_JOINT_UPPER_RAD)})  # fmt: skip
    return arms


def to_raw_metadata(upstream: UpstreamMetadata, record: ImportRecord, robot_keys: list[str],
                    file_names: list[str]) -> RawMetadata:  # fmt: skip
    """The platform's metadata for an imported episode (see the module doc)."""
    order = camera_order(upstream.cameras, file_names)
    ended = parse_upstream_time(upstream.timestamp) or record.imported_at
    suffix = {Path(n).stem: Path(n).suffix for n in file_names}
    cameras = [{"name": c, "type": "zed" if suffix.get(c, "").startswith(".svo") else "realsense",
                "upside_down": c in FLIPPED_CAMERAS} for c in order]  # fmt: skip
    # One (host, camera) sample per RealSense camera: offset = host - camera.
    samples = {
        name: [(host, host - offset)]
        for name, offset in upstream.realsense_clock_offsets.items()
        for host in [upstream.camera_start_times_ns.get(name, 0)]
    }
    return RawMetadata.model_validate({
        **upstream.model_dump(),
        "task_name": record.task,
        "task_instruction": record.task_instruction or upstream.task_instruction,
        "metadata_version": 2,  # the seed recorder's key names
        "episode_id": record.episode_id, "episode_index": record.episode_index,
        "teacher": record.teacher, "rig": record.rig, "verdict": record.verdict,
        "reference_camera": record.reference_camera or (order[0] if order else ""),
        "started_at": ended - timedelta(seconds=upstream.duration_s), "ended_at": ended,
        "clock_offset_samples": samples,
        "software_version": SOFTWARE,
        "rig_config": {"name": record.rig, "arms": _arms(robot_keys)},
        "camera_config": {"cameras": cameras},
    })  # fmt: skip
