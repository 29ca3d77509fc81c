"""The object store interface, its value types, key naming and the tree upload.

Two implementations sit beside this file: `local.LocalObjectStore` (a directory; the default
when no bucket is configured, and the test double) and `s3.S3ObjectStore` (boto3).

Every object is written with the SHA-256 its caller declares; the store checks the bytes it
stored against it and refuses (ChecksumMismatchError) when they differ. An object already
present with the same size and SHA-256 is not sent again, so re-running an interrupted upload
only sends what is missing.
"""

from __future__ import annotations

import logging
import re
import threading
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

from raiden_platform.atomic_files import sha256_file as sha256_file  # re-exported
from raiden_platform.errors import ChecksumMismatchError, InvalidNameError
from raiden_platform.manifest_paths import path_problem

logger = logging.getLogger(__name__)

EpisodeArea = Literal["raw", "processed"]
ByteProgress = Callable[[int], None]
"""Called with each increment of bytes sent (possibly from worker threads)."""
TreeProgress = Callable[[int, int], None]
"""Called with (done_bytes, total_bytes) while a tree uploads."""

MANIFEST_NAME = "manifest.json"
#: What temp files of a download or a local object start with (never a valid object name).
TEMP_PREFIX = ".raiden-tmp-"
HASH_BLOCK_BYTES = 1 << 20
MAX_KEY_BYTES = 1024  # the S3 limit, applied to both stores so keys stay portable
_SHA256_HEX = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True, slots=True)
class ObjectInfo:
    """What a store knows about one object without reading it. `sha256` (hex) is None when the
    store cannot tell without rehashing (for example S3 listings, or objects written by other
    tools)."""

    key: str
    size_bytes: int
    sha256: str | None


@dataclass(frozen=True, slots=True)
class PutResult:
    """The outcome of one `put_file`: where the object is and whether it had to be sent."""

    key: str
    uri: str
    size_bytes: int
    sha256: str
    skipped: bool  # True: an identical object was already there and nothing was sent


class TreeFile(NamedTuple):
    """One file of a tree upload, as recorded in the manifest or in `episode_files`."""

    relative_path: str
    sha256: str
    size_bytes: int


def check_sha256(value: str) -> str:
    """The lower-case hex digest, or ValueError: a malformed digest is a bug in the caller."""
    digest = value.strip().lower()
    if not _SHA256_HEX.fullmatch(digest):
        raise ValueError(f"not a SHA-256 hex digest: {value!r}")
    return digest


def _key_problem(key: str) -> str | None:
    problem = path_problem(key)
    if problem is None and len(key.encode()) > MAX_KEY_BYTES:
        problem = f"it is longer than {MAX_KEY_BYTES} bytes"
    return problem


def is_valid_key(key: str) -> bool:
    return _key_problem(key) is None


def check_key(key: str) -> str:
    """Return `key` if it is a portable object key: relative, '/'-separated, no '', '.' or '..'
    segments, no backslashes or control characters, at most 1024 UTF-8 bytes."""
    problem = _key_problem(key)
    if problem is not None:
        raise InvalidNameError(f"invalid object key {key!r}: {problem}")
    return key


def _check_segment(what: str, value: str) -> str:
    if not value or "/" in value or value in (".", "..") or path_problem(value):
        raise InvalidNameError(f"invalid {what} {value!r} for an object key: one path segment")
    return value


def episode_key(
    prefix: str,
    rig: str,
    task: str,
    episode_uuid: uuid.UUID | str,
    kind: EpisodeArea,
    relative_path: str,
) -> str:
    """`<prefix>/<rig>/<task>/<episode_uuid>/<kind>/<relative_path>`.

    `prefix` may be empty or several segments (surrounding slashes are ignored).
    `relative_path` is a posix path inside the episode directory; `..`, absolute paths and
    backslashes are refused (InvalidNameError), so a manifest cannot aim outside its episode.
    """
    if kind not in ("raw", "processed"):
        raise InvalidNameError(f"invalid episode area {kind!r}: use 'raw' or 'processed'")
    try:
        canonical_uuid = str(uuid.UUID(str(episode_uuid)))
    except ValueError:
        raise InvalidNameError(f"invalid episode UUID {str(episode_uuid)!r}") from None
    problem = path_problem(relative_path)
    if problem is not None:
        raise InvalidNameError(f"invalid file path {relative_path!r} in an episode: {problem}")
    parts = [_check_segment("rig", rig), _check_segment("task", task), canonical_uuid, kind]
    prefix = prefix.strip("/")
    if prefix:
        check_key(prefix)
        parts.insert(0, prefix)
    return check_key("/".join([*parts, relative_path]))


class ObjectStore(ABC):
    """A flat namespace of immutable-until-replaced objects addressed by '/'-separated keys."""

    @abstractmethod
    def put_file(
        self,
        local_path: Path,
        key: str,
        *,
        sha256: str,
        progress: ByteProgress | None = None,
        check_existing: bool = True,
    ) -> PutResult:
        """Store `local_path` under `key`, declaring its SHA-256 (hex).

        Skipped when an object with the same size and SHA-256 is already there (unless
        `check_existing` is False, for callers that already know the key is absent). The stored
        bytes are verified against `sha256`; on a mismatch ChecksumMismatchError is raised and
        no object with the wrong content is left under `key`. A reader never sees a partial
        object. `progress` gets the increments of bytes sent (nothing when skipped). OSError
        reading `local_path` propagates unchanged.
        """

    @abstractmethod
    def head(self, key: str) -> ObjectInfo | None:
        """The object's size and SHA-256 (if known), or None if there is no object `key`."""

    def exists(self, key: str) -> bool:
        return self.head(key) is not None

    @abstractmethod
    def get_file(self, key: str, local_path: Path) -> None:
        """Download `key` to `local_path` atomically, checking the SHA-256 when it is known.
        NotFoundError if there is no such object."""

    @abstractmethod
    def list(self, prefix: str) -> list[ObjectInfo]:
        """Every object whose key starts with `prefix` (a plain string prefix, as in S3),
        sorted by key."""

    @abstractmethod
    def uri(self, key: str) -> str:
        """Where the object lives, for people and the database: `s3://…` or `file:///…`."""


class _TreeProgress:
    """Adds up byte increments from several threads into (done, total) calls."""

    def __init__(self, total_bytes: int, report: TreeProgress | None) -> None:
        self.total_bytes = total_bytes
        self._done_bytes = 0
        self._report = report
        self._lock = threading.Lock()

    def add(self, increment: int) -> None:
        if self._report is None:
            return
        with self._lock:
            # s3transfer reports a negative increment when it rewinds a part to retry it.
            self._done_bytes = min(max(self._done_bytes + increment, 0), self.total_bytes)
            self._report(self._done_bytes, self.total_bytes)


def upload_tree(
    store: ObjectStore,
    root_dir: Path,
    key_prefix: str,
    files: Sequence[TreeFile | tuple[str, str, int]],
    manifest_name: str | None = MANIFEST_NAME,
    *,
    progress: TreeProgress | None = None,
    manifest_dir: Path | None = None,
) -> list[PutResult]:
    """Upload `files` (relative to `root_dir`) to `<key_prefix>/<relative_path>`, the manifest
    last, and return one PutResult per file in upload order.

    The manifest is the completion marker: a reader that finds it can trust every other file
    is there. It is `root_dir/manifest_name`, taken from `files` if listed there and hashed
    here otherwise (a manifest does not list itself). `manifest_name=None` uploads no marker.
    `manifest_dir`: the manifest is there, not in `root_dir` (an imported episode's files stay
    in upstream's directory, its manifest is in the data dir).
    A file whose size differs from the declared one raises ChecksumMismatchError before
    anything is sent for it. Objects already present are skipped, so a re-run resumes.
    """
    entries = [TreeFile(*entry) for entry in files]
    for entry in entries:
        problem = path_problem(entry.relative_path)
        if problem is not None:
            raise InvalidNameError(f"invalid file path {entry.relative_path!r}: {problem}")
    if manifest_name is not None:
        manifest = next((e for e in entries if e.relative_path == manifest_name), None)
        entries = [e for e in entries if e.relative_path != manifest_name]
        if manifest is None:
            manifest = _describe_local_file(manifest_dir or root_dir, manifest_name)
        entries.append(manifest)

    prefix = key_prefix.strip("/")
    keys = [f"{prefix}/{e.relative_path}" if prefix else e.relative_path for e in entries]
    # One listing instead of one HEAD per file: a first upload then sends nothing but PUTs.
    present = {info.key: info for info in store.list(prefix + "/")} if prefix else None
    tracker = _TreeProgress(sum(e.size_bytes for e in entries), progress)
    results: list[PutResult] = []
    for entry, key in zip(entries, keys, strict=True):
        is_manifest = manifest_name is not None and entry is entries[-1]
        base = manifest_dir if is_manifest and manifest_dir is not None else root_dir
        local_path = base / entry.relative_path
        size_bytes = local_path.stat().st_size
        if size_bytes != entry.size_bytes:
            raise ChecksumMismatchError(
                f"{local_path} has {size_bytes} bytes, but {entry.size_bytes} were recorded "
                f"for it; not uploading it to {store.uri(key)}",
                key=key,
                expected=f"{entry.size_bytes} bytes",
                actual=f"{size_bytes} bytes",
                found_in="local file",
            )
        listed = None if present is None else present.get(key)
        check_existing = present is None or (listed is not None and listed.size_bytes == size_bytes)
        result = store.put_file(
            local_path, key, sha256=entry.sha256, progress=tracker.add,
            check_existing=check_existing,
        )  # fmt: skip
        if result.skipped:
            tracker.add(size_bytes)
        results.append(result)
    sent = sum(r.size_bytes for r in results if not r.skipped)
    logger.debug(  # callers report it (artifacts, run rows, progress bars)
        "uploaded %d files under %s (%d skipped as already present, %d bytes sent)",
        len(results), store.uri(prefix) if prefix else "the store root",
        sum(r.skipped for r in results), sent,
    )  # fmt: skip
    return results


def download_tree(
    store: ObjectStore,
    root_dir: Path,
    files: Sequence[tuple[str, TreeFile]],
) -> int:
    """Download each `(key, file)` to `root_dir/<file.relative_path>` and check it is exactly
    the file described (size and SHA-256, hashed here whatever the store knows). Returns the
    bytes fetched. A path outside `root_dir` is refused (InvalidNameError) before anything
    is fetched; a file that differs raises ChecksumMismatchError (found in the stored object)
    and is removed; a missing object raises NotFoundError."""
    for _key, entry in files:
        problem = path_problem(entry.relative_path)
        if problem is not None:
            raise InvalidNameError(f"invalid file path {entry.relative_path!r}: {problem}")
    fetched = 0
    for key, entry in files:
        local_path = root_dir / entry.relative_path
        store.get_file(key, local_path)
        size_bytes = local_path.stat().st_size
        actual = sha256_file(local_path) if size_bytes == entry.size_bytes else None
        if actual != entry.sha256:
            local_path.unlink()
            found = f"{size_bytes} bytes" if actual is None else f"sha256 {actual}"
            expected = (f"{entry.size_bytes} bytes" if actual is None
                        else f"sha256 {entry.sha256}")  # fmt: skip
            raise ChecksumMismatchError(
                f"{store.uri(key)} has {found}, but its manifest lists {entry.relative_path} "
                f"with {expected}",
                key=key, expected=expected, actual=found, found_in="stored object",
            )  # fmt: skip
        fetched += size_bytes
    return fetched


def _describe_local_file(root_dir: Path, relative_path: str) -> TreeFile:
    path = root_dir / relative_path
    return TreeFile(relative_path, sha256_file(path), path.stat().st_size)
