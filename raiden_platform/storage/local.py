"""LocalObjectStore: objects as plain files under a root directory.

The embedded default when no bucket is configured, and the test double for S3.

    <root>/<key>                     the object's bytes, readable with any tool
    <root>/.raiden-meta/<key>.json   its SHA-256, plus the size, inode and mtime it describes

Every write goes to a temp file in the object's directory (`.raiden-tmp-…`), is fsynced and
renamed over the final name with mode 0644 (`atomic_files.atomic_writer`), so a reader sees
the old object or the new one, never part of one. The sidecar is written after the rename
and trusted only while the file still has the size, inode and mtime it records; otherwise
the SHA-256 is reported as unknown and the next put rewrites the object. Nothing is ever
written outside the root.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import stat
from pathlib import Path
from typing import IO

from raiden_platform.atomic_files import atomic_writer
from raiden_platform.errors import (
    ChecksumMismatchError,
    InvalidNameError,
    NotFoundError,
    StorageError,
    UploadError,
)
from raiden_platform.storage.base import (
    HASH_BLOCK_BYTES,
    TEMP_PREFIX,
    ByteProgress,
    ObjectInfo,
    ObjectStore,
    PutResult,
    check_key,
    check_sha256,
    is_valid_key,
)

logger = logging.getLogger(__name__)

META_DIR = ".raiden-meta"
RESERVED_PREFIX = ".raiden-"  # key segments starting with this would collide with our files


def _copy_hashing(source: IO[bytes], target: IO[bytes], progress: ByteProgress | None) -> str:
    digest = hashlib.sha256()
    while block := source.read(HASH_BLOCK_BYTES):
        digest.update(block)
        target.write(block)
        if progress is not None:
            progress(len(block))
    return digest.hexdigest()


class LocalObjectStore(ObjectStore):
    """Objects under `root` (created on the first write)."""

    def __init__(self, root: Path) -> None:
        self.root = root.expanduser().resolve()

    def __repr__(self) -> str:
        return f"LocalObjectStore({str(self.root)!r})"

    # --- paths -----------------------------------------------------------------------------

    def _object_path(self, key: str) -> Path:
        """The file for `key`, refusing keys that are unsafe or would resolve outside the root
        (through `..` or a symlink already inside it)."""
        segments = check_key(key).split("/")
        if any(segment.startswith(RESERVED_PREFIX) for segment in segments):
            raise InvalidNameError(
                f"invalid object key {key!r}: segments starting with {RESERVED_PREFIX!r} are "
                "reserved by the local object store"
            )
        path = self.root.joinpath(*segments)
        if not path.resolve().is_relative_to(self.root):
            raise InvalidNameError(f"object key {key!r} resolves outside the store at {self.root}")
        return path

    def _sidecar_path(self, key: str) -> Path:
        *directories, name = key.split("/")
        return self.root.joinpath(META_DIR, *directories, name + ".json")

    def _recorded_sha256(self, key: str, st: os.stat_result) -> str | None:
        """The sidecar's SHA-256 if it describes exactly this file, else None."""
        try:
            recorded = json.loads(self._sidecar_path(key).read_bytes())
            matches = (
                recorded["size_bytes"] == st.st_size
                and recorded["inode"] == st.st_ino
                and recorded["mtime_ns"] == st.st_mtime_ns
            )
            return check_sha256(recorded["sha256"]) if matches else None
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None  # missing, half-written or foreign: unknown, never trusted

    def _write_sidecar(self, key: str, path: Path, sha256: str) -> None:
        st = path.stat()
        sidecar = self._sidecar_path(key)
        sidecar.parent.mkdir(parents=True, exist_ok=True)
        record = {
            "sha256": sha256,
            "size_bytes": st.st_size,
            "inode": st.st_ino,
            "mtime_ns": st.st_mtime_ns,
        }
        with atomic_writer(sidecar, durable=False, temp_prefix=TEMP_PREFIX) as handle:
            handle.write(json.dumps(record).encode())

    # --- the interface ---------------------------------------------------------------------

    def put_file(
        self,
        local_path: Path,
        key: str,
        *,
        sha256: str,
        progress: ByteProgress | None = None,
        check_existing: bool = True,
    ) -> PutResult:
        path = self._object_path(key)
        expected = check_sha256(sha256)
        uri = self.uri(key)
        with local_path.open("rb") as source:
            size_bytes = os.fstat(source.fileno()).st_size
            if check_existing:
                existing = self.head(key)
                if existing == ObjectInfo(key, size_bytes, expected):
                    logger.debug("%s is already stored with sha256 %s; skipped", uri, expected)
                    return PutResult(key, uri, size_bytes, expected, skipped=True)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_writer(path, temp_prefix=TEMP_PREFIX) as target:
                    actual = _copy_hashing(source, target, progress)
                    if actual != expected:
                        raise ChecksumMismatchError(
                            f"{local_path} has sha256 {actual}, not the declared {expected}; "
                            f"not stored at {uri}",
                            key=key, expected=expected, actual=actual, found_in="local file",
                        )  # fmt: skip
                self._write_sidecar(key, path, expected)
            except OSError as exc:
                raise UploadError(f"cannot store {uri}: {exc}", key=key) from exc
        logger.debug("stored %s (%d bytes, sha256 %s)", uri, size_bytes, expected)
        return PutResult(key, uri, size_bytes, expected, skipped=False)

    def head(self, key: str) -> ObjectInfo | None:
        path = self._object_path(key)
        try:
            st = path.stat()
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:
            raise StorageError(f"cannot read {self.uri(key)}: {exc}", key=key) from exc
        if not stat.S_ISREG(st.st_mode):
            return None  # a directory: only a prefix of other keys
        return ObjectInfo(key, st.st_size, self._recorded_sha256(key, st))

    def get_file(self, key: str, local_path: Path) -> None:
        info = self.head(key)
        if info is None:
            raise NotFoundError("object", self.uri(key))
        local_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with (
                self._object_path(key).open("rb") as source,
                atomic_writer(local_path, temp_prefix=TEMP_PREFIX) as target,
            ):
                actual = _copy_hashing(source, target, None)
                if info.sha256 is not None and actual != info.sha256:
                    raise ChecksumMismatchError(
                        f"{self.uri(key)} has sha256 {actual}, but {info.sha256} was stored",
                        key=key, expected=info.sha256, actual=actual, found_in="stored object",
                    )  # fmt: skip
        except OSError as exc:
            raise StorageError(f"cannot read {self.uri(key)}: {exc}", key=key) from exc

    def list(self, prefix: str) -> list[ObjectInfo]:
        # Walk only the directory the prefix's complete segments name.
        *directories, _partial = prefix.split("/")
        if directories and (
            not is_valid_key("/".join(directories))
            or any(d.startswith(RESERVED_PREFIX) for d in directories)
        ):
            return []  # no valid key can start with this prefix
        start = self.root.joinpath(*directories)
        if not start.resolve().is_relative_to(self.root) or not start.is_dir():
            return []
        found: list[ObjectInfo] = []
        for directory, subdirs, names in os.walk(start):
            subdirs[:] = [d for d in subdirs if not d.startswith(RESERVED_PREFIX)]
            for name in names:
                if name.startswith(RESERVED_PREFIX):
                    continue  # a temp file: an object that does not exist yet
                path = Path(directory, name)
                key = path.relative_to(self.root).as_posix()
                if not key.startswith(prefix) or path.is_symlink():
                    continue
                try:
                    st = path.stat()
                except FileNotFoundError:
                    continue  # replaced or removed while we walked
                found.append(ObjectInfo(key, st.st_size, self._recorded_sha256(key, st)))
        return sorted(found, key=lambda info: info.key)

    def uri(self, key: str) -> str:
        return self.root.joinpath(*check_key(key).split("/")).as_uri()
