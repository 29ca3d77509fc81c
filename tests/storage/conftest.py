"""Storage fixtures: both stores behind one `StoreCase` for the shared contract tests. The S3
API on loopback (moto in server mode, once per session), its client and a fresh bucket per
test come from `tests.fixtures.s3`."""

from __future__ import annotations

import errno
import hashlib
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from boto3.s3.transfer import TransferConfig
from botocore.exceptions import ConnectionClosedError

from raiden_platform.storage import LocalObjectStore, ObjectStore
from raiden_platform.storage.s3 import S3ObjectStore
from tests.fixtures.s3 import ACCESS_KEY_ID as ACCESS_KEY_ID  # re-exported for the tests
from tests.fixtures.s3 import SECRET_ACCESS_KEY as SECRET_ACCESS_KEY

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client

MIB = 1 << 20
TEST_PART_BYTES = 5 * MIB  # S3's minimum part size keeps the multipart tests small and fast


@pytest.fixture
def client_hooks(s3_client: S3Client) -> Iterator[Callable[[str, Callable[..., Any]], None]]:
    """Register botocore event handlers on the shared client for this test only."""
    registered: list[tuple[str, Callable[..., Any]]] = []

    def register(event: str, handler: Callable[..., Any]) -> None:
        s3_client.meta.events.register(event, handler)
        registered.append((event, handler))

    yield register
    for event, handler in registered:
        s3_client.meta.events.unregister(event, handler)


def small_transfer_config() -> TransferConfig:
    return TransferConfig(
        multipart_threshold=TEST_PART_BYTES, multipart_chunksize=TEST_PART_BYTES, max_concurrency=4
    )


@pytest.fixture
def s3_store(s3_client: S3Client, bucket: str) -> S3ObjectStore:
    return S3ObjectStore(s3_client, bucket, transfer_config=small_transfer_config())


@dataclass
class RequestLog:
    """S3 operations as the client sent them, recorded through botocore's event hooks."""

    operations: list[str] = field(default_factory=list)

    def record(self, model: Any, **_: Any) -> None:
        self.operations.append(model.name)

    def count(self, *names: str) -> int:
        return sum(op in names for op in self.operations)


@pytest.fixture
def s3_requests(client_hooks: Callable[[str, Callable[..., Any]], None]) -> RequestLog:
    log = RequestLog()
    client_hooks("before-call.s3", log.record)
    return log


@dataclass
class StoreCase:
    """One store under the contract tests, with a count of the object writes it performed and a
    switch that makes writes fail part-way (S3: the connection drops after the first part;
    local: the disk fills up before the data is synced)."""

    name: str
    store: ObjectStore
    writes: Callable[[], int]
    failing: bool = False
    part_bytes: int = TEST_PART_BYTES

    def fail_writes(self, failing: bool = True) -> None:
        self.failing = failing


@pytest.fixture(params=["local", "s3"])
def store_case(
    request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> StoreCase:
    if request.param == "s3":
        store: S3ObjectStore = request.getfixturevalue("s3_store")
        hooks: Callable[[str, Callable[..., Any]], None] = request.getfixturevalue("client_hooks")
        log: RequestLog = request.getfixturevalue("s3_requests")
        case = StoreCase("s3", store, lambda: log.count("PutObject", "UploadPart"))

        def drop_connection(request: Any, **_: Any) -> None:
            if case.failing and log.count("UploadPart") > 1:
                raise ConnectionClosedError(endpoint_url=request.url)

        hooks("before-send.s3.UploadPart", drop_connection)
        return case

    root = tmp_path / "store"
    renames: list[str] = []
    real_replace, real_fsync = os.replace, os.fsync
    case = StoreCase("local", LocalObjectStore(root), lambda: len(renames))

    def counting_replace(src: Any, dst: Any, **kwargs: Any) -> None:
        # An object write ends in exactly one rename onto a path under the root outside the
        # sidecar directory.
        target = Path(dst)
        if target.is_relative_to(root) and ".raiden-meta" not in target.relative_to(root).parts:
            renames.append(str(target))
        real_replace(src, dst, **kwargs)

    def filling_fsync(fd: int) -> None:
        if case.failing:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "replace", counting_replace)
    monkeypatch.setattr(os, "fsync", filling_fsync)
    return case


@dataclass(frozen=True)
class SourceFile:
    path: Path
    sha256: str
    size_bytes: int


@pytest.fixture
def make_file(tmp_path: Path) -> Callable[..., SourceFile]:
    """Write a file of `size_bytes` deterministic pseudo-random bytes (seeded)."""
    source_dir = tmp_path / "source"

    def make(name: str, size_bytes: int, seed: int = 0) -> SourceFile:
        path = source_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        data = _pseudo_random(size_bytes, seed)
        path.write_bytes(data)
        return SourceFile(path, hashlib.sha256(data).hexdigest(), size_bytes)

    return make


def _pseudo_random(size_bytes: int, seed: int) -> bytes:
    block = hashlib.sha256(f"raiden-{seed}".encode()).digest() * 2048  # 64 KiB
    # Vary every block so parts of a large file differ from each other.
    blocks = (
        hashlib.sha256(i.to_bytes(8, "big") + block[:32]).digest() + block[32:]
        for i in range(size_bytes // len(block) + 1)
    )
    return b"".join(blocks)[:size_bytes]
