"""Files that are either whole or absent: write to a temp file in the same directory, fsync,
rename over the final name, fsync the directory. A crash at any instant leaves the old file
or the new one, never half of one.

Every file is written with mode 0644 whatever the umask: raw episodes, processed episodes and
stored objects are data for other users too (a worker or a trainer running as someone else).
`mkstemp` alone would leave them 0600.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

CHUNK = 1 << 20
FILE_MODE = 0o644
#: Temp files start with this (and a dot, so listings and globs skip them).
TEMP_PREFIX = "."
_NAME_KEPT = 100  # of the final name in the temp name, so a long name stays under 255 bytes


def fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_writer(
    path: Path,
    mode: str = "wb",
    *,
    durable: bool = True,
    file_mode: int = FILE_MODE,
    temp_prefix: str = TEMP_PREFIX,
) -> Iterator[IO[Any]]:
    """Yield a file to write; on success it replaces `path` atomically (with `file_mode`), on
    error it vanishes. `durable` fsyncs the data and the directory; a file that can be rebuilt
    (a cache, a sidecar) may skip that. The temp file is `<temp_prefix><name>.<random>.partial`
    beside `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp_name = tempfile.mkstemp(
        prefix=f"{temp_prefix}{path.name[:_NAME_KEPT]}.", suffix=".partial", dir=path.parent
    )
    temp = Path(temp_name)
    try:
        os.fchmod(fd, file_mode)
        with os.fdopen(fd, mode) as handle:
            yield handle
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(temp, path)
        if durable:
            fsync_dir(path.parent)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: Path, data: bytes) -> None:
    with atomic_writer(path) as handle:
        handle.write(data)


def write_json_atomic(path: Path, value: Any) -> None:
    write_bytes_atomic(path, (json.dumps(value, indent=2, sort_keys=False) + "\n").encode())


def write_with(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Atomically write whatever `write(handle)` produces (e.g. np.savez into a handle)."""
    with atomic_writer(path) as handle:
        write(handle)


def sha256_stream(handle: IO[bytes]) -> str:
    """The SHA-256 (hex) of what is left to read in `handle`."""
    digest = hashlib.sha256()
    while block := handle.read(CHUNK):
        digest.update(block)
    return digest.hexdigest()


def sha256_file(path: Path) -> str:
    with path.open("rb") as handle:
        return sha256_stream(handle)
