"""LocalObjectStore beyond the shared contract: the root boundary, atomic writes under a real
kill, and when the SHA-256 sidecar is (not) trusted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from raiden_platform.errors import ChecksumMismatchError, InvalidNameError, UploadError
from raiden_platform.storage import LocalObjectStore, ObjectInfo, sha256_file
from tests.storage.conftest import MIB, SourceFile

MakeFile = Callable[..., SourceFile]
REPO = Path(__file__).resolve().parents[2]


def _all_paths(directory: Path) -> set[Path]:
    return set(directory.rglob("*"))


def test_layout_is_plain_files_with_a_sidecar(tmp_path: Path, make_file: MakeFile) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 1000)

    store.put_file(source.path, "raiden/ep/a.bin", sha256=source.sha256)

    stored = tmp_path / "store" / "raiden" / "ep" / "a.bin"
    assert stored.read_bytes() == source.path.read_bytes()
    assert stored.stat().st_mode & 0o777 == 0o644
    sidecar = json.loads((tmp_path / "store/.raiden-meta/raiden/ep/a.bin.json").read_text())
    assert sidecar["sha256"] == source.sha256
    assert store.uri("raiden/ep/a.bin") == stored.as_uri()
    assert [i.key for i in store.list("")] == ["raiden/ep/a.bin"]  # the sidecar is not an object


def test_nothing_is_written_outside_the_root(tmp_path: Path, make_file: MakeFile) -> None:
    root = tmp_path / "store"
    source = make_file("a.bin", 5000)
    outside = tmp_path / "outside"
    outside.mkdir()
    root.mkdir()
    (root / "link").symlink_to(outside, target_is_directory=True)
    before = _all_paths(tmp_path) - _all_paths(root)
    store = LocalObjectStore(root)

    for key in ["../outside/a.bin", "link/a.bin", "x/../../outside/a.bin", "/tmp/a.bin"]:
        with pytest.raises(InvalidNameError):
            store.put_file(source.path, key, sha256=source.sha256)
    for key in [".raiden-meta/a.bin", "ep/.raiden-tmp-a.bin"]:
        with pytest.raises(InvalidNameError, match="reserved"):
            store.put_file(source.path, key, sha256=source.sha256)
    store.put_file(source.path, "ep/a.bin", sha256=source.sha256)
    store.get_file("ep/a.bin", root / "ep" / "copy.bin")  # a destination inside: fine

    assert _all_paths(tmp_path) - _all_paths(root) == before
    assert list(outside.iterdir()) == []
    assert store.list("link/") == []


def test_a_killed_writer_leaves_no_partial_object(tmp_path: Path, make_file: MakeFile) -> None:
    source = make_file("big.bin", 8 * MIB)
    root = tmp_path / "store"
    # The child stalls after its first MiB, as if the machine froze mid-copy, and is SIGKILLed.
    child_code = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from raiden_platform.storage import LocalObjectStore\n"
        "def stall(n):\n"
        "    print('writing', flush=True)\n"
        "    time.sleep(60)\n"
        f"LocalObjectStore(Path({str(root)!r})).put_file(Path({str(source.path)!r}), 'ep/big.bin',"
        f" sha256={source.sha256!r}, progress=stall)\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", child_code], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "writing"
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=10)
        if child.stdout is not None:
            child.stdout.close()

    store = LocalObjectStore(root)
    assert store.head("ep/big.bin") is None
    assert store.list("") == []
    leftovers = [p.name for p in (root / "ep").iterdir()]
    assert len(leftovers) == 1 and leftovers[0].startswith(".raiden-tmp-big.bin.")  # invisible
    assert not store.put_file(source.path, "ep/big.bin", sha256=source.sha256).skipped
    assert store.head("ep/big.bin") == ObjectInfo("ep/big.bin", source.size_bytes, source.sha256)


def test_a_failed_write_removes_its_temp_file(
    tmp_path: Path, make_file: MakeFile, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 3 * MIB)

    def disk_full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(UploadError, match="No space left") as caught:
        store.put_file(source.path, "ep/a.bin", sha256=source.sha256)

    assert caught.value.key == "ep/a.bin"
    assert str(tmp_path / "store") in str(caught.value)
    assert list((tmp_path / "store" / "ep").iterdir()) == []


def test_source_changing_during_the_copy_is_detected(tmp_path: Path, make_file: MakeFile) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 3 * MIB)

    def rewrite_source(increment: int) -> None:
        with source.path.open("r+b") as handle:  # another process writing the file meanwhile
            handle.seek(2 * MIB)
            handle.write(b"\xff" * 16)

    with pytest.raises(ChecksumMismatchError) as caught:
        store.put_file(source.path, "ep/a.bin", sha256=source.sha256, progress=rewrite_source)

    assert caught.value.found_in == "local file"
    assert store.head("ep/a.bin") is None
    assert list((tmp_path / "store" / "ep").iterdir()) == []


def test_damage_to_a_stored_object_is_caught_on_download(
    tmp_path: Path, make_file: MakeFile
) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 100_000)
    store.put_file(source.path, "ep/a.bin", sha256=source.sha256)
    stored = tmp_path / "store" / "ep" / "a.bin"
    st = stored.stat()
    with stored.open("r+b") as handle:  # bit rot: same size, inode and mtime
        handle.seek(500)
        handle.write(b"\x00")
    os.utime(stored, ns=(st.st_atime_ns, st.st_mtime_ns))

    with pytest.raises(ChecksumMismatchError) as caught:
        store.get_file("ep/a.bin", tmp_path / "out.bin")

    assert caught.value.found_in == "stored object"
    assert caught.value.expected == source.sha256
    assert not (tmp_path / "out.bin").exists()


def test_a_stale_sidecar_is_not_trusted(tmp_path: Path, make_file: MakeFile) -> None:
    store = LocalObjectStore(tmp_path / "store")
    v1 = make_file("v1.bin", 50_000, seed=1)
    v2 = make_file("v2.bin", 50_000, seed=2)
    store.put_file(v1.path, "ep/a.bin", sha256=v1.sha256)
    # Another writer replaces the file (same size) without updating the sidecar, as a crash
    # between the rename and the sidecar write would leave it.
    stored = tmp_path / "store" / "ep" / "a.bin"
    replacement = stored.with_name("replacement")
    replacement.write_bytes(v2.path.read_bytes())
    os.replace(replacement, stored)

    assert store.head("ep/a.bin") == ObjectInfo("ep/a.bin", 50_000, None)
    result = store.put_file(v1.path, "ep/a.bin", sha256=v1.sha256)
    assert not result.skipped  # unknown content is rewritten, never assumed identical
    assert sha256_file(stored) == v1.sha256
    assert store.head("ep/a.bin") == ObjectInfo("ep/a.bin", 50_000, v1.sha256)


@pytest.mark.parametrize("sidecar_text", ["", "{", '{"sha256": 3}', "[]", '{"sha256": "zz"}'])
def test_a_broken_sidecar_means_unknown(
    tmp_path: Path, make_file: MakeFile, sidecar_text: str
) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 1000)
    store.put_file(source.path, "ep/a.bin", sha256=source.sha256)
    (tmp_path / "store/.raiden-meta/ep/a.bin.json").write_text(sidecar_text)

    assert store.head("ep/a.bin") == ObjectInfo("ep/a.bin", 1000, None)
    assert not store.put_file(source.path, "ep/a.bin", sha256=source.sha256).skipped


def test_a_key_that_is_a_directory(tmp_path: Path, make_file: MakeFile) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 10)
    store.put_file(source.path, "ep/a/b.bin", sha256=source.sha256)

    assert store.head("ep/a") is None  # a prefix, not an object (as in S3)
    with pytest.raises(UploadError) as caught:
        store.put_file(source.path, "ep/a", sha256=source.sha256)
    assert caught.value.key == "ep/a"
    with pytest.raises(UploadError):
        store.put_file(source.path, "ep/a/b.bin/c", sha256=source.sha256)


def test_list_is_a_string_prefix_and_sorted(tmp_path: Path, make_file: MakeFile) -> None:
    store = LocalObjectStore(tmp_path / "store")
    source = make_file("a.bin", 10)
    for key in ["b/2", "a/x/1", "ab/1", "a/1"]:
        store.put_file(source.path, key, sha256=source.sha256)
    (tmp_path / "store" / "a" / ".raiden-tmp-half-written").write_bytes(b"partial")

    assert [i.key for i in store.list("a")] == ["a/1", "a/x/1", "ab/1"]
    assert [i.key for i in store.list("a/")] == ["a/1", "a/x/1"]
    assert [i.key for i in store.list("")] == ["a/1", "a/x/1", "ab/1", "b/2"]
    assert all(i.sha256 == source.sha256 for i in store.list(""))
    assert store.list("../") == []
    assert store.list("nothing/") == []


def test_an_absent_root_is_an_empty_store(tmp_path: Path) -> None:
    store = LocalObjectStore(tmp_path / "not-yet")
    assert store.head("a") is None
    assert store.list("") == []
    assert not (tmp_path / "not-yet").exists()
