"""Reading an episode's processed files for the console: from the data dir or, when they are
not there, from the object store. Never a path outside either.

A relative path is first checked as an object key (no `..`, no absolute path, no backslash or
control character); a local file must then resolve, symlinks followed, to a regular file
inside the data dir; an object is fetched only under the key `episode_files` records for that
very path, into a cache named by its SHA-256 (checked by the store on the way).
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from raiden_platform.db.models import EpisodeFile
from raiden_platform.db.states import FileKind
from raiden_platform.errors import InvalidNameError, NotFoundError, StorageError
from raiden_platform.storage import ObjectStore, check_key

logger = logging.getLogger(__name__)

MANIFEST = "manifest.json"
MAX_FILE_BYTES = 64 << 20  # a processed PNG or lowdim.npz is far smaller


@dataclass(frozen=True, slots=True)
class ProcessedLocation:
    """Where one episode's processed files are read from."""

    episode_id: uuid.UUID
    local_dir: Path | None  # inside the data dir, with its manifest: read from here
    in_store: bool  # some processed files have object keys: read what is missing from there

    @property
    def source(self) -> str:
        if self.local_dir is not None:
            return "data dir"
        return "object store" if self.in_store else "nowhere"

    @property
    def available(self) -> bool:
        return self.local_dir is not None or self.in_store


class ProcessedFiles:
    """Reads processed files of episodes. `store` is made on first use (S3 clients are slow to
    build and most pages read only local files)."""

    def __init__(self, data_dir: Path, store: Callable[[], ObjectStore], cache_dir: Path) -> None:
        self.data_dir = data_dir.resolve()
        self._make_store = store
        self._store: ObjectStore | None = None
        self._lock = threading.Lock()
        self.cache_dir = cache_dir

    @property
    def store(self) -> ObjectStore:
        with self._lock:
            if self._store is None:
                self._store = self._make_store()
            return self._store

    def inside(self, path: Path) -> Path | None:
        """`path` resolved (symlinks followed), if that is inside the data dir."""
        try:
            resolved = path.resolve(strict=True)
        except (OSError, RuntimeError):  # missing, or a symlink loop
            return None
        return resolved if resolved.is_relative_to(self.data_dir) else None

    def locate(
        self, session: Session, episode_id: uuid.UUID, processed_path: str | None
    ) -> ProcessedLocation:
        local = None
        if processed_path:
            directory = self.inside(self.data_dir / processed_path)
            if directory is not None and directory.is_dir():
                manifest = self.inside(directory / MANIFEST)
                local = directory if manifest is not None and manifest.is_file() else None
        in_store = session.scalar(
            select(EpisodeFile.id)
            .where(EpisodeFile.episode_id == episode_id, EpisodeFile.kind == FileKind.PROCESSED,
                   EpisodeFile.s3_key.is_not(None))
            .limit(1)
        ) is not None  # fmt: skip
        return ProcessedLocation(episode_id, local, in_store)

    def read(self, session: Session, where: ProcessedLocation, relative_path: str) -> bytes:
        """The bytes of one processed file. InvalidNameError for a path that is not a plain
        relative one or leads out of the data dir; NotFoundError when neither place has it."""
        try:
            check_key(relative_path)
        except InvalidNameError:
            raise InvalidNameError(f"refused file path {relative_path[:80]!r}") from None
        if where.local_dir is not None:
            candidate = where.local_dir / relative_path
            resolved = self.inside(candidate)
            if resolved is None and (candidate.is_symlink() or candidate.exists()):
                raise InvalidNameError(f"{relative_path!r} leads outside the data dir: refused")
            if resolved is not None and resolved.is_file():
                return _read_capped(resolved)
        if where.in_store:
            return self._from_store(session, where.episode_id, relative_path)
        raise NotFoundError("processed file", relative_path, "it is not in the data dir")

    def _from_store(self, session: Session, episode_id: uuid.UUID, relative_path: str) -> bytes:
        row = session.execute(
            select(EpisodeFile.s3_key, EpisodeFile.sha256)
            .where(EpisodeFile.episode_id == episode_id, EpisodeFile.kind == FileKind.PROCESSED,
                   EpisodeFile.relative_path == relative_path)
        ).one_or_none()  # fmt: skip
        if row is None or row.s3_key is None:
            raise NotFoundError("processed file", relative_path, "not in the data dir or the store")
        cached = self.cache_dir / row.sha256
        if not cached.is_file():
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            try:
                self.store.get_file(check_key(row.s3_key), cached)
            except NotFoundError:
                raise NotFoundError(
                    "processed file", relative_path, f"its object {row.s3_key} is gone too"
                ) from None
            except StorageError as exc:
                logger.warning("cannot fetch %s: %s", row.s3_key, exc)
                raise
        return _read_capped(cached)


def _read_capped(path: Path) -> bytes:
    if path.stat().st_size > MAX_FILE_BYTES:
        raise InvalidNameError(f"{path.name} is larger than {MAX_FILE_BYTES >> 20} MB: not served")
    return path.read_bytes()
