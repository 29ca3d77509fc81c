"""An episode part: one episode exported on its own (its rows as parquet, one MP4 per video
feature, its stats), addressed by its export key so a later release reuses it as it is. A
release is written from parts without decoding or encoding a frame (`lerobot_release`).

    <part>/part.json        length, task, features, videos, stats, the timeline's figures
    <part>/data.parquet     the episode's rows, every column but episode_index/index/task_index
    <part>/videos/<key>.mp4
    <part>/manifest.json    sha256 and size of every file; written last (the commit marker)
"""

from __future__ import annotations

import errno
import hashlib
import json
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from raiden_platform.atomic_files import fsync_dir, sha256_file
from raiden_platform.errors import DatasetError

PART_FILE = "part.json"
DATA_FILE = "data.parquet"
VIDEOS_DIR = "videos"
MANIFEST_FILE = "manifest.json"


@dataclass(frozen=True)
class EpisodePart:
    path: Path
    meta: dict[str, Any]

    @property
    def export_key(self) -> str:
        return str(self.meta["export_key"])

    @property
    def length(self) -> int:
        return int(self.meta["length"])

    @property
    def task(self) -> str:
        return str(self.meta["task"])

    @property
    def features(self) -> dict[str, Any]:
        return dict(self.meta["features"])

    @property
    def stats(self) -> dict[str, Any]:
        return dict(self.meta["stats"])

    def video(self, key: str) -> Path:
        return self.path / VIDEOS_DIR / f"{key}.mp4"


def file_entries(root: Path, exclude: tuple[str, ...] = (MANIFEST_FILE,)) -> list[dict[str, Any]]:
    """{path, bytes, sha256} of every file under `root`, sorted, manifest excluded."""
    entries = []
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        relative = file.relative_to(root).as_posix()
        if relative in exclude:
            continue
        entries.append(
            {"path": relative, "bytes": file.stat().st_size, "sha256": sha256_file(file)}
        )
    return entries


def write_manifest(root: Path, **fields: Any) -> dict[str, Any]:
    """Write `root/manifest.json` over the files now under `root`, as the last file."""
    manifest = {**fields, "created_at": datetime.now(UTC).isoformat(), "files": file_entries(root)}
    data = json.dumps(manifest, indent=1).encode()
    (root / MANIFEST_FILE).write_bytes(data)
    return manifest


def manifest_sha256(root: Path) -> str:
    return hashlib.sha256((root / MANIFEST_FILE).read_bytes()).hexdigest()


def staging_dir(target: Path) -> Path:
    return target.parent / f".staging-{target.name}-{uuid.uuid4().hex[:8]}"


def commit_dir(staging: Path, target: Path) -> None:
    """Rename a finished staging dir into place (replacing an incomplete one)."""
    if target.exists():
        shutil.rmtree(target)
    staging.rename(target)
    fsync_dir(target.parent)


@contextmanager
def staged(target: Path) -> Iterator[Path]:
    """A staging dir beside `target`, renamed to `target` when the block succeeds and removed
    when it fails, so `target` is whole or absent. A full disk is one DatasetError."""
    staging = staging_dir(target)
    try:
        staging.mkdir(parents=True)
        yield staging
        commit_dir(staging, target)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if exc.errno == errno.ENOSPC:
            raise DatasetError(
                f"no space left on the device writing {target}; free some and build again "
                "(episodes already exported are kept)"
            ) from None
        raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def part_problems(part: EpisodePart) -> list[str]:
    """How the part's files differ from its manifest (empty: as exported and verified), so a
    part changed after its export, whose verdict would no longer hold, is not joined."""
    listed = {f["path"]: f for f in json.loads((part.path / MANIFEST_FILE).read_text())["files"]}
    present = {e["path"]: e for e in file_entries(part.path)}
    problems = [f"{p} is missing" for p in sorted(set(listed) - set(present))]
    problems += [f"{p} is not in its manifest" for p in sorted(set(present) - set(listed))]
    problems += [
        f"{p} differs from its manifest"
        for p in sorted(set(listed) & set(present))
        if (listed[p]["sha256"], int(listed[p]["bytes"]))
        != (present[p]["sha256"], present[p]["bytes"])
    ]
    return problems


def load_part(path: Path) -> EpisodePart | None:
    """The part at `path` if it is complete (its manifest is there), else None."""
    if not (path / MANIFEST_FILE).is_file() or not (path / PART_FILE).is_file():
        return None
    try:
        return EpisodePart(path, json.loads((path / PART_FILE).read_text()))
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path / PART_FILE}: unreadable episode part ({exc})") from None
