"""The ObjectStore contract, run unchanged on LocalObjectStore and on S3ObjectStore (moto server),
plus key naming and the tree upload."""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path

import pytest

from raiden_platform.errors import (
    ChecksumMismatchError,
    InvalidNameError,
    NotFoundError,
    UploadError,
)
from raiden_platform.storage import (
    ObjectInfo,
    ObjectStore,
    PutResult,
    TreeFile,
    episode_key,
    sha256_file,
    upload_tree,
)
from raiden_platform.storage.base import ByteProgress, check_key
from tests.storage.conftest import MIB, SourceFile, StoreCase

MakeFile = Callable[..., SourceFile]
EPISODE = uuid.UUID("0b6c3c1e-8a57-4a51-9d1e-6f0d6f1b2a33")


# --- keys -------------------------------------------------------------------------------------


def test_episode_key_layout() -> None:
    key = episode_key("raiden", "sim", "pick_cube", EPISODE, "raw", "cameras/scene.svo2")
    assert key == f"raiden/sim/pick_cube/{EPISODE}/raw/cameras/scene.svo2"
    assert episode_key("", "sim", "t", str(EPISODE).upper(), "processed", "a.png") == (
        f"sim/t/{EPISODE}/processed/a.png"
    )
    assert episode_key("/lab/raiden/", "sim", "t", EPISODE, "raw", "m.json").startswith(
        "lab/raiden/sim/"
    )


@pytest.mark.parametrize(
    "relative_path",
    [
        "../escape",
        "a/../../b",
        "/etc/passwd",
        "cameras\\scene.svo2",
        "",
        "a//b",
        "./a",
        "a/.",
        "a\0b",
    ],
)
def test_episode_key_refuses_unsafe_paths(relative_path: str) -> None:
    with pytest.raises(InvalidNameError, match="invalid file path"):
        episode_key("raiden", "sim", "pick_cube", EPISODE, "raw", relative_path)


@pytest.mark.parametrize(
    ("field", "value"), [("rig", "a/b"), ("rig", ".."), ("task", ""), ("uuid", "not-a-uuid")]
)
def test_episode_key_refuses_bad_segments(field: str, value: str) -> None:
    args = {"rig": "sim", "task": "pick_cube", "uuid": str(EPISODE)} | {field: value}
    with pytest.raises(InvalidNameError):
        episode_key("raiden", args["rig"], args["task"], args["uuid"], "raw", "a.bin")


def test_episode_key_refuses_unknown_area() -> None:
    with pytest.raises(InvalidNameError, match="episode area"):
        episode_key("raiden", "sim", "t", EPISODE, "cooked", "a.bin")  # type: ignore[arg-type]


def test_check_key_limits_length() -> None:
    assert check_key("a" * 1024) == "a" * 1024
    with pytest.raises(InvalidNameError, match="longer than 1024"):
        check_key("é" * 513)


# --- the contract, on both stores --------------------------------------------------------------


def test_round_trip(store_case: StoreCase, make_file: MakeFile, tmp_path: Path) -> None:
    store = store_case.store
    source = make_file("robot_data.npz", 300_000)
    key = "raiden/sim/t/ep/raw/robot_data.npz"
    assert store.head(key) is None
    assert not store.exists(key)

    result = store.put_file(source.path, key, sha256=source.sha256)

    assert result == PutResult(key, store.uri(key), source.size_bytes, source.sha256, False)
    assert store.head(key) == ObjectInfo(key, source.size_bytes, source.sha256)
    assert store.exists(key)
    assert [info.key for info in store.list("raiden/sim/")] == [key]
    assert [(i.key, i.size_bytes) for i in store.list("raiden/sim/t/ep/raw/robot")] == [
        (key, source.size_bytes)
    ]
    assert store.list("raiden/other/") == []
    target = tmp_path / "download" / "robot_data.npz"
    store.get_file(key, target)
    assert target.read_bytes() == source.path.read_bytes()
    assert store.uri(key).startswith("s3://" if store_case.name == "s3" else "file:///")
    assert store.uri(key).endswith("/raiden/sim/t/ep/raw/robot_data.npz")


def test_identical_object_is_not_sent_again(store_case: StoreCase, make_file: MakeFile) -> None:
    source = make_file("a.bin", 200_000)
    store_case.store.put_file(source.path, "k/a.bin", sha256=source.sha256)
    writes = store_case.writes()
    sent: list[int] = []

    again = store_case.store.put_file(
        source.path, "k/a.bin", sha256=source.sha256, progress=sent.append
    )

    assert again.skipped
    assert store_case.writes() == writes == 1
    assert sent == []


def test_changed_content_is_sent_again(
    store_case: StoreCase, make_file: MakeFile, tmp_path: Path
) -> None:
    old = make_file("v1.bin", 100_000, seed=1)
    new = make_file("v2.bin", 100_000, seed=2)
    store_case.store.put_file(old.path, "k/a.bin", sha256=old.sha256)

    result = store_case.store.put_file(new.path, "k/a.bin", sha256=new.sha256)

    assert not result.skipped
    assert store_case.writes() == 2
    assert store_case.store.head("k/a.bin") == ObjectInfo("k/a.bin", new.size_bytes, new.sha256)
    store_case.store.get_file("k/a.bin", tmp_path / "out.bin")
    assert sha256_file(tmp_path / "out.bin") == new.sha256


def test_large_file_round_trip_and_skip(
    store_case: StoreCase, make_file: MakeFile, tmp_path: Path
) -> None:
    # Over the (test) multipart threshold: three 5 MiB parts on S3.
    source = make_file("cameras/scene.svo2", 2 * store_case.part_bytes + MIB)
    sent: list[int] = []

    result = store_case.store.put_file(
        source.path, "ep/scene.svo2", sha256=source.sha256, progress=sent.append
    )

    assert not result.skipped
    assert sum(sent) == source.size_bytes
    assert store_case.store.head("ep/scene.svo2") == ObjectInfo(
        "ep/scene.svo2", source.size_bytes, source.sha256
    )
    writes = store_case.writes()
    assert store_case.store.put_file(source.path, "ep/scene.svo2", sha256=source.sha256).skipped
    assert store_case.writes() == writes
    store_case.store.get_file("ep/scene.svo2", tmp_path / "back.svo2")
    assert sha256_file(tmp_path / "back.svo2") == source.sha256


@pytest.mark.parametrize("size_mib", [0.1, 11], ids=["single-part", "multipart"])
def test_file_not_matching_its_declared_sha256_is_refused(
    store_case: StoreCase, make_file: MakeFile, size_mib: float
) -> None:
    source = make_file("a.bin", int(size_mib * MIB))
    declared = "0" * 64

    with pytest.raises(ChecksumMismatchError) as caught:
        store_case.store.put_file(source.path, "k/a.bin", sha256=declared)

    error = caught.value
    assert (error.key, error.expected, error.actual) == ("k/a.bin", declared, source.sha256)
    assert error.found_in == "local file"
    assert "k/a.bin" in str(error)
    assert store_case.store.head("k/a.bin") is None  # nothing wrong is left under the key


class Interrupted(Exception):
    pass


def test_a_write_failing_part_way_leaves_no_object(
    store_case: StoreCase, make_file: MakeFile
) -> None:
    source = make_file("big.bin", 2 * store_case.part_bytes + MIB)
    store_case.fail_writes()

    with pytest.raises(UploadError) as caught:
        store_case.store.put_file(source.path, "k/big.bin", sha256=source.sha256)

    assert caught.value.key == "k/big.bin"
    assert store_case.store.head("k/big.bin") is None
    assert store_case.store.list("k/") == []
    store_case.fail_writes(False)
    assert not store_case.store.put_file(source.path, "k/big.bin", sha256=source.sha256).skipped
    assert store_case.store.head("k/big.bin") is not None


@pytest.mark.parametrize("key", ["../outside", "a/../../b", "/abs/key", "a\\b", "a//b", ""])
def test_unsafe_keys_are_refused(
    store_case: StoreCase, make_file: MakeFile, tmp_path: Path, key: str
) -> None:
    source = make_file("a.bin", 10)
    store = store_case.store
    with pytest.raises(InvalidNameError):
        store.put_file(source.path, key, sha256=source.sha256)
    with pytest.raises(InvalidNameError):
        store.head(key)
    with pytest.raises(InvalidNameError):
        store.get_file(key, tmp_path / "x")
    with pytest.raises(InvalidNameError):
        store.uri(key)
    assert store_case.writes() == 0


def test_get_file_of_a_missing_object(store_case: StoreCase, tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match="nothing/here"):
        store_case.store.get_file("nothing/here", tmp_path / "x")
    assert not (tmp_path / "x").exists()


# --- upload_tree -------------------------------------------------------------------------------


class RecordingStore(ObjectStore):
    """Delegates to a real store and records the order of put_file calls; can fail one key."""

    def __init__(self, inner: ObjectStore, fail_on: str | None = None) -> None:
        self.inner = inner
        self.fail_on = fail_on
        self.put_keys: list[str] = []

    def put_file(
        self,
        local_path: Path,
        key: str,
        *,
        sha256: str,
        progress: ByteProgress | None = None,
        check_existing: bool = True,
    ) -> PutResult:
        self.put_keys.append(key)
        if key == self.fail_on:
            raise Interrupted(key)
        return self.inner.put_file(
            local_path, key, sha256=sha256, progress=progress, check_existing=check_existing
        )

    def head(self, key: str) -> ObjectInfo | None:
        return self.inner.head(key)

    def get_file(self, key: str, local_path: Path) -> None:
        self.inner.get_file(key, local_path)

    def list(self, prefix: str) -> list[ObjectInfo]:
        return self.inner.list(prefix)

    def uri(self, key: str) -> str:
        return self.inner.uri(key)


def _episode_tree(make_file: MakeFile) -> tuple[Path, list[TreeFile]]:
    files = [
        make_file("ep/manifest.json", 300, seed=9),  # listed first on purpose
        make_file("ep/metadata.json", 2_000, seed=1),
        make_file("ep/robot_data.npz", 150_000, seed=2),
        make_file("ep/cameras/scene.db3", 400_000, seed=3),
    ]
    root = files[0].path.parent
    return root, [
        TreeFile(f.path.relative_to(root).as_posix(), f.sha256, f.size_bytes) for f in files
    ]


def test_upload_tree_sends_the_manifest_last(store_case: StoreCase, make_file: MakeFile) -> None:
    root, files = _episode_tree(make_file)
    recorder = RecordingStore(store_case.store)
    reports: list[tuple[int, int]] = []

    results = upload_tree(
        recorder, root, "raiden/sim/t/ep/raw", files, progress=lambda d, t: reports.append((d, t))
    )

    total = sum(f.size_bytes for f in files)
    assert recorder.put_keys[-1] == "raiden/sim/t/ep/raw/manifest.json"
    assert sorted(recorder.put_keys) == sorted(
        f"raiden/sim/t/ep/raw/{f.relative_path}" for f in files
    )
    assert [r.key for r in results] == recorder.put_keys
    assert not any(r.skipped for r in results)
    assert reports[-1] == (total, total)
    assert [d for d, _ in reports] == sorted(d for d, _ in reports)
    for entry in files:
        info = store_case.store.head(f"raiden/sim/t/ep/raw/{entry.relative_path}")
        assert info == ObjectInfo(info.key if info else "", entry.size_bytes, entry.sha256)


def test_upload_tree_hashes_an_unlisted_manifest(
    store_case: StoreCase, make_file: MakeFile
) -> None:
    root, files = _episode_tree(make_file)
    data_files = [f for f in files if f.relative_path != "manifest.json"]

    results = upload_tree(store_case.store, root, "p", data_files)

    assert results[-1].key == "p/manifest.json"
    assert results[-1].sha256 == sha256_file(root / "manifest.json")


def test_interrupted_tree_upload_resumes_without_resending(
    store_case: StoreCase, make_file: MakeFile
) -> None:
    root, files = _episode_tree(make_file)
    prefix = "raiden/sim/t/ep/raw"
    failing = RecordingStore(store_case.store, fail_on=f"{prefix}/cameras/scene.db3")
    with pytest.raises(Interrupted):
        upload_tree(failing, root, prefix, files)
    assert store_case.store.head(f"{prefix}/manifest.json") is None  # not complete: no marker
    done_before = store_case.writes()
    assert done_before == 2

    results = upload_tree(store_case.store, root, prefix, files)

    assert [r.skipped for r in results] == [True, True, False, False]
    assert store_case.writes() == done_before + 2  # the camera file and the manifest only
    assert upload_tree(store_case.store, root, prefix, files)[-1].skipped  # a re-run is a no-op
    assert store_case.writes() == done_before + 2


def test_upload_tree_refuses_a_file_that_changed_size(
    store_case: StoreCase, make_file: MakeFile
) -> None:
    root, files = _episode_tree(make_file)
    (root / "robot_data.npz").write_bytes(b"truncated")

    with pytest.raises(ChecksumMismatchError, match=r"robot_data\.npz has 9 bytes"):
        upload_tree(store_case.store, root, "p", files)
    assert store_case.store.head("p/manifest.json") is None


def test_upload_tree_refuses_paths_outside_the_tree(store_case: StoreCase, tmp_path: Path) -> None:
    with pytest.raises(InvalidNameError, match=r"'\.\.'"):
        upload_tree(store_case.store, tmp_path, "p", [("../secret", "0" * 64, 1)])
    assert store_case.writes() == 0


def test_importing_the_package_does_not_load_boto3() -> None:
    # The CLI imports the storage package; boto3 (about 0.3 s) loads only with a bucket.
    import subprocess
    import sys

    code = "import sys, raiden_platform.storage\nassert 'boto3' not in sys.modules\n"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("umask", [0o022, 0o077], ids=["umask022", "umask077"])
def test_stored_and_downloaded_files_are_0644(
    store_case: StoreCase, make_file: MakeFile, tmp_path: Path, umask: int
) -> None:
    import os
    import stat

    source = make_file("a.bin", 1000)
    previous = os.umask(umask)
    try:
        store_case.store.put_file(source.path, "k/a.bin", sha256=source.sha256)
        store_case.store.get_file("k/a.bin", tmp_path / "back" / "a.bin")
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "back" / "a.bin").stat().st_mode) == 0o644
    if store_case.name == "local":
        stored = Path(store_case.store.uri("k/a.bin").removeprefix("file://"))
        assert stat.S_IMODE(stored.stat().st_mode) == 0o644
