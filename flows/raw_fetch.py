"""Where a worker finds the raw episode it converts: in its own data dir when it is there (the
rig itself, or a data dir shared over NFS), else fetched from the object store into a scratch
directory, by the keys the rig's after-commit upload recorded, and checked file by file
against the raw manifest's SHA-256 before anything reads it. Nothing assumes a path another
machine has; the scratch copy is removed when the run ends.

    <data_dir>/scratch/<episode uuid>/     the fetched raw episode (manifest.json and its files)
"""

from __future__ import annotations

import logging
import shutil
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prefect import task
from pydantic import ValidationError

from flows.bookkeeping import opaque
from flows.context import FlowContext
from raiden_platform.db.engine import session_scope
from raiden_platform.db.files import files_of
from raiden_platform.db.processing import EpisodeWork
from raiden_platform.db.states import FileKind
from raiden_platform.episode import Manifest
from raiden_platform.errors import (
    EpisodeDataError,
    InvalidNameError,
    NotFoundError,
    RawEpisodeUnavailableError,
)
from raiden_platform.storage import MANIFEST_NAME, TreeFile, download_tree

logger = logging.getLogger(__name__)

SCRATCH_DIR = "scratch"


@dataclass(frozen=True, slots=True)
class RawSource:
    """The raw episode a run reads: `directory`, and where it came from."""

    directory: Path
    fetched_from: str | None = None  # the store URI of its manifest, when fetched
    files: int = 0
    bytes_fetched: int = 0
    seconds: float = 0.0

    def parameters(self) -> dict[str, object]:
        """For the convert stage's run row."""
        if self.fetched_from is None:
            return {"raw": "local"}
        return {"raw": "fetched", "raw_manifest": self.fetched_from, "raw_files": self.files,
                "raw_bytes": self.bytes_fetched, "raw_seconds": round(self.seconds, 3)}  # fmt: skip


def scratch_dir(data_dir: Path, episode_id: uuid.UUID) -> Path:
    return data_dir / SCRATCH_DIR / str(episode_id)


def local_raw(directory: Path, episode_id: uuid.UUID) -> bool:
    """Whether `directory` holds this episode's committed raw files (its manifest names it)."""
    try:
        manifest = Manifest.model_validate_json((directory / MANIFEST_NAME).read_text())
    except (OSError, ValidationError):
        return False
    return manifest.episode_id == episode_id


@dataclass(frozen=True, slots=True)
class _RawKeys:
    """Each raw file's key: as the rig's upload recorded it, else by the naming rule under
    `prefix` (an episode registered after the fact has no recorded keys)."""

    prefix: str  # "<...>/raw/"
    recorded: dict[str, str]

    def of(self, relative_path: str) -> str:
        return self.recorded.get(relative_path, self.prefix + relative_path)


def _keys(ctx: FlowContext, work: EpisodeWork) -> _RawKeys:
    with session_scope(ctx.sessions) as session:
        rows = files_of(session, work.episode_id, FileKind.RAW)
        recorded = {f.relative_path: f.s3_key for f in rows if f.s3_key}
    # The recorded keys name their prefix (whatever s3_prefix the rig had); else this worker's.
    prefixes = {key[: -len(path)] for path, key in recorded.items() if key.endswith("/" + path)}
    prefix = prefixes.pop() if len(prefixes) == 1 else ctx.key_prefix(work, "raw") + "/"
    return _RawKeys(prefix, recorded)


def find_raw(ctx: FlowContext, work: EpisodeWork, options: dict[str, Any], *,
             label: str) -> RawSource:  # fmt: skip
    """The episode's raw directory on this worker: its own if it holds the episode, else a
    verified copy fetched from the store (`fetch_raw` with the task `options`)."""
    local = ctx.raw_dir(work)
    if local_raw(local, work.episode_id):
        return RawSource(local)
    return fetch_raw.with_options(**options)(opaque(ctx), work, label=label)


@task(name="fetch-raw", task_run_name="fetch-raw-{label}", persist_result=False)
def fetch_raw(ctx: FlowContext, work: EpisodeWork, *, label: str) -> RawSource:
    """A verified copy of the raw episode from the store, in this worker's scratch dir.
    RawEpisodeUnavailableError when it is in neither (retried by a later sweep);
    EpisodeDataError when the stored manifest is not this episode's or unreadable;
    ChecksumMismatchError when a stored file differs from its manifest; StorageError (retried
    by the task's options) when the store cannot be reached."""
    local = ctx.raw_dir(work)
    started = time.perf_counter()
    target = scratch_dir(ctx.data_dir, work.episode_id)
    shutil.rmtree(target, ignore_errors=True)  # a copy a dead run left
    keys = _keys(ctx, work)
    manifest_key = keys.of(MANIFEST_NAME)
    try:
        ctx.store.get_file(manifest_key, target / MANIFEST_NAME)
    except NotFoundError:
        raise RawEpisodeUnavailableError(
            f"{label}: the raw episode is neither in {local} nor in the object store "
            f"({ctx.store.uri(manifest_key)}); the rig uploads its recordings after each "
            "commit (`raiden record` with a bucket configured); an imported episode is "
            "processed where its source directory is readable", key=manifest_key,
        ) from None  # fmt: skip
    manifest_path = target / MANIFEST_NAME
    try:
        manifest = Manifest.model_validate_json(manifest_path.read_text())
    except (OSError, ValidationError) as exc:
        raise EpisodeDataError(f"{ctx.store.uri(manifest_key)}: not a raw manifest "
                               f"({type(exc).__name__})", path=manifest_key) from None  # fmt: skip
    if manifest.episode_id != work.episode_id:
        raise EpisodeDataError(f"{ctx.store.uri(manifest_key)} is the manifest of episode "
                               f"{manifest.episode_id}, not {work.episode_id}",
                               path=manifest_key)  # fmt: skip
    files = [(keys.of(e.path), TreeFile(e.path, e.sha256, e.bytes)) for e in manifest.files]
    try:
        fetched = download_tree(ctx.store, target, files)
    except InvalidNameError as exc:
        raise EpisodeDataError(f"{ctx.store.uri(manifest_key)}: {exc}",
                               path=manifest_key) from None  # fmt: skip
    except NotFoundError as exc:
        raise RawEpisodeUnavailableError(
            f"{label}: the raw episode is only partly in the object store ({exc})",
            key=manifest_key,
        ) from None
    source = RawSource(target, ctx.store.uri(manifest_key), len(files), fetched,
                       time.perf_counter() - started)  # fmt: skip
    logger.info("%s: fetched the raw episode (%d files, %d bytes) from %s into %s", label,
                source.files, fetched, source.fetched_from, target)  # fmt: skip
    return source


@contextmanager
def scratch_removed(data_dir: Path, episode_id: uuid.UUID) -> Iterator[None]:
    """Remove the episode's scratch copy (if any) when the run ends, however it ends."""
    try:
        yield
    finally:
        shutil.rmtree(scratch_dir(data_dir, episode_id), ignore_errors=True)
