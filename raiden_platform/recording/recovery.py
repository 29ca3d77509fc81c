"""Finding and recovering incomplete episodes (e-stop, Ctrl-C, crash, power cut).

Nothing is deleted. An episode directory under raw/ without a manifest, or whose manifest
says `complete: false`, gets its joint chunks consolidated into robot_data.npz, a metadata.json
rebuilt from what was known at its start, a manifest marked incomplete, and is moved to
quarantine/<task>/<NNNN>-<uuid8>/. Its index becomes free again, so numbering stays dense.
"""

from __future__ import annotations

import json
import logging
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from raiden_platform import episode as layout
from raiden_platform.episode import Manifest, RawMetadata
from raiden_platform.recording.episode_writer import PARTIAL_METADATA_FILE, finish_episode
from raiden_platform.recording.joint_stream import TIMESTAMPS, consolidate_chunks

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RecoveredEpisode:
    episode_id: uuid.UUID
    task: str
    index: int
    quarantine_dir: Path
    robot_samples: int
    robot_seconds: float
    reason: str
    metadata: RawMetadata


def is_incomplete(directory: Path) -> bool:
    manifest_path = directory / layout.MANIFEST_FILE
    if not manifest_path.exists():
        return True
    try:
        return not Manifest.model_validate_json(manifest_path.read_text()).complete
    except ValueError:
        return True  # an unreadable manifest cannot vouch for anything


def is_foreign(directory: Path) -> bool:
    """An imported episode's record, or an upstream episode copied in (its metadata.json
    has no episode_id, and no recording of ours is under way): never recovered, since
    recovery rewrites and moves files."""
    if (directory / layout.IMPORT_RECORD_FILE).exists():
        return True
    if (directory / PARTIAL_METADATA_FILE).exists():
        return False
    known = _known(directory)
    return bool(known) and "episode_id" not in known


def find_incomplete(data_dir: Path) -> list[Path]:
    raw = data_dir / layout.RAW_DIR
    if not raw.is_dir():
        return []
    return [
        episode_dir
        for task in sorted(p for p in raw.iterdir() if p.is_dir())
        for index in layout.existing_indices(data_dir, task.name)
        if is_incomplete(episode_dir := layout.episode_dir(data_dir, task.name, index))
        and not is_foreign(episode_dir)
    ]


def _known(directory: Path) -> dict[str, Any]:
    for name in (layout.METADATA_FILE, PARTIAL_METADATA_FILE):
        path = directory / name
        if path.exists():
            try:
                value = json.loads(path.read_text())
                if isinstance(value, dict):
                    return value
            except (OSError, ValueError) as exc:
                logger.warning("unreadable %s: %s", path, exc)
    return {}


def recover_episode(data_dir: Path, directory: Path, software_version: str) -> RecoveredEpisode:
    known = _known(directory)
    task, index = directory.parent.name, int(directory.name)
    chunks = directory / layout.ROBOT_CHUNKS_DIR
    consolidated = directory / layout.ROBOT_DATA_FILE
    if chunks.is_dir():
        stamps = consolidate_chunks(chunks).get(TIMESTAMPS, np.zeros(0, dtype=np.int64))
    elif consolidated.exists():  # committed as incomplete, or crashed after consolidating
        with np.load(consolidated, allow_pickle=False) as data:
            stamps = data[TIMESTAMPS] if TIMESTAMPS in data.files else np.zeros(0, np.int64)
    else:
        stamps = np.zeros(0, dtype=np.int64)
    seconds = float((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 else 0.0
    now = datetime.now(UTC)
    started = known.get("started_at") or now.isoformat()
    reason = known.get("stop_reason") if known.get("complete") is False else None
    reason = reason or "interrupted: recovered after the recorder stopped mid-episode"
    cameras = list(known.get("cameras", []))
    metadata = RawMetadata.model_validate(
        {
            **known,
            "task_name": known.get("task_name", task),
            "task_instruction": known.get("task_instruction", ""),
            "timestamp": now.isoformat(),
            "duration_s": round(seconds, 3),
            "robot_frames": len(stamps),
            "robot_hz": round(len(stamps) / seconds, 1) if seconds > 0 else 0.0,
            "cameras": cameras,
            "camera_fps": known.get("camera_fps", 30),
            "complete": False,
            "episode_id": known.get("episode_id", str(uuid.uuid4())),
            "episode_index": index,
            "teacher": known.get("teacher", ""),
            "rig": known.get("rig", ""),
            "reference_camera": known.get("reference_camera", cameras[0] if cameras else ""),
            "started_at": started,
            "ended_at": known.get("ended_at", now.isoformat()),
            "stop_reason": reason,
            "software_version": known.get("software_version", software_version),
        }
    )
    finish_episode(directory, metadata)
    target = layout.task_dir(data_dir, task, layout.QUARANTINE_DIR) / (
        f"{index:04d}-{str(metadata.episode_id)[:8]}"
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    directory.rename(target)
    logger.warning(
        "episode %s/%04d (%s) was incomplete (%s): kept in %s",
        task,
        index,
        metadata.episode_id,
        reason,
        target,
    )
    return RecoveredEpisode(
        metadata.episode_id, task, index, target, len(stamps), seconds, reason, metadata
    )


def recover_all(data_dir: Path, software_version: str) -> list[RecoveredEpisode]:
    return [recover_episode(data_dir, d, software_version) for d in find_incomplete(data_dir)]
