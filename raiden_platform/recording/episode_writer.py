"""EpisodeWriter: one raw episode directory, written so that a crash at any instant loses at
most the last joint flush and never leaves a half-written file under a final name.

Order of events: `metadata.partial.json` (what is known at start) -> camera recordings and
joint chunks while recording -> at commit, robot_data.npz, metadata.json, then manifest.json
last. The manifest is the commit marker: no manifest, no committed episode.
"""

from __future__ import annotations

import logging
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform import episode as layout
from raiden_platform.atomic_files import sha256_file, write_json_atomic, write_with
from raiden_platform.episode import Manifest, ManifestEntry, RawMetadata
from raiden_platform.recording.joint_stream import JointStream, consolidate_chunks

logger = logging.getLogger(__name__)

PARTIAL_METADATA_FILE = "metadata.partial.json"


def write_robot_data(path: Path, arrays: dict[str, npt.NDArray[Any]]) -> None:
    # Uncompressed: compression saves under 20 % on noisy float joints and costs 15x the time.
    write_with(path, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]


def build_manifest(directory: Path, episode_id: Any, complete: bool) -> Manifest:
    files = [
        ManifestEntry(
            path=p.relative_to(directory).as_posix(), bytes=p.stat().st_size, sha256=sha256_file(p)
        )
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != layout.MANIFEST_FILE and not p.name.endswith(".partial")
    ]
    return Manifest(episode_id=episode_id, complete=complete, created_at=datetime.now(UTC),
                    files=files)  # fmt: skip


class EpisodeWriter:
    def __init__(self, directory: Path, start_info: dict[str, Any],
                 flush_interval_s: float = 0.5) -> None:  # fmt: skip
        if (directory / layout.MANIFEST_FILE).exists():
            raise FileExistsError(f"{directory} already holds a committed episode")
        self.directory = directory
        (directory / layout.CAMERAS_DIR).mkdir(parents=True, exist_ok=True)
        write_json_atomic(directory / PARTIAL_METADATA_FILE, start_info)
        self.joints = JointStream(directory / layout.ROBOT_CHUNKS_DIR, flush_interval_s)

    def camera_path(self, name: str, extension: str) -> Path:
        return self.directory / layout.CAMERAS_DIR / f"{name}{extension}"

    def commit(self, metadata: RawMetadata) -> Manifest:
        """Consolidate the joints, write metadata and, last, the manifest."""
        self.joints.close()
        finish_episode(self.directory, metadata)
        return load_manifest_or_fail(self.directory)


def finish_episode(directory: Path, metadata: RawMetadata) -> Manifest:
    """The common end of commit and recovery: robot_data.npz from the chunks, metadata.json,
    manifest.json (its `complete` copies the metadata's), chunks and partial metadata gone."""
    chunks_dir = directory / layout.ROBOT_CHUNKS_DIR
    arrays = consolidate_chunks(chunks_dir) if chunks_dir.is_dir() else {}
    if arrays:
        write_robot_data(directory / layout.ROBOT_DATA_FILE, arrays)
    write_json_atomic(directory / layout.METADATA_FILE, metadata_json(metadata))
    shutil.rmtree(chunks_dir, ignore_errors=True)
    (directory / PARTIAL_METADATA_FILE).unlink(missing_ok=True)
    manifest = build_manifest(directory, metadata.episode_id, metadata.complete)
    write_json_atomic(directory / layout.MANIFEST_FILE, manifest.model_dump(mode="json"))
    return manifest


def metadata_json(metadata: RawMetadata) -> dict[str, Any]:
    """metadata.json's content: the per-camera rates only where they differ (the seed has
    only `camera_fps`)."""
    data = metadata.model_dump(mode="json")
    if not data.get("camera_fps_by_camera"):
        data.pop("camera_fps_by_camera", None)
    return data


def load_manifest_or_fail(directory: Path) -> Manifest:
    return Manifest.model_validate_json((directory / layout.MANIFEST_FILE).read_text())


def verify_manifest(directory: Path) -> list[str]:
    """Problems found checking every file against the manifest (empty when intact)."""
    path = directory / layout.MANIFEST_FILE
    if not path.exists():
        return [f"{directory}: no manifest (not committed)"]
    manifest = load_manifest_or_fail(directory)
    problems = []
    for entry in manifest.files:
        file = directory / entry.path
        if not file.exists():
            problems.append(f"{entry.path}: missing")
        elif file.stat().st_size != entry.bytes or sha256_file(file) != entry.sha256:
            problems.append(f"{entry.path}: content differs from the manifest")
    return problems
