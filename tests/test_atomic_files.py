"""Whole-or-absent files are written 0644 whatever the umask: raw and processed episodes are
read by workers and trainers running as other users."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.atomic_files import atomic_writer, write_json_atomic, write_with


@pytest.fixture(params=[0o022, 0o077], ids=["umask022", "umask077"])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    previous = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(previous)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_written_files_are_0644(tmp_path: Path, umask: int) -> None:
    tmp_path = tmp_path / "episode"
    write_json_atomic(tmp_path / "metadata.json", {"a": 1})
    write_with(tmp_path / "robot_data.npz", lambda handle: np.savez(handle, t=np.arange(3)))
    with atomic_writer(tmp_path / "sidecar.json", durable=False) as handle:
        handle.write(b"{}")
    for name in ("metadata.json", "robot_data.npz", "sidecar.json"):
        assert _mode(tmp_path / name) == 0o644, (name, oct(umask))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "metadata.json", "robot_data.npz", "sidecar.json"
    ]  # fmt: skip


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path: Path, umask: int) -> None:
    tmp_path = tmp_path / "episode"
    target = tmp_path / "manifest.json"
    write_json_atomic(target, {"v": 1})
    with pytest.raises(RuntimeError), atomic_writer(target) as handle:
        handle.write(b"half")
        raise RuntimeError("disk gone")
    assert target.read_text().strip() == '{\n  "v": 1\n}'
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
