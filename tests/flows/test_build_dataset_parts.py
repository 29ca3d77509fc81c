"""The aggregating run's fetch of the parts: a stored part that is not the export asked for
is one error naming the episode and the key, the first failed fetch stops the rest, and two
fetches of one tree do not delete each other's staging."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import pytest

from flows import build_dataset as build_module
from flows import dataset_store
from flows.context import FlowContext
from raiden_platform.datasets.parts import EpisodePart, part_problems, write_manifest
from raiden_platform.errors import DatasetError
from raiden_platform.storage import LocalObjectStore


def _write_part(root: Path, export_key: str | None) -> None:
    root.mkdir(parents=True)
    if export_key is not None:
        (root / "part.json").write_text(json.dumps({"export_key": export_key}))
    (root / "manifest.json").write_text(json.dumps({"files": []}))


def _ctx(tmp_path: Path) -> FlowContext:
    settings = SimpleNamespace(data_dir=tmp_path / "data", s3_prefix="raiden")
    return cast(FlowContext, SimpleNamespace(settings=settings, store=None, data_dir=tmp_path))


@pytest.mark.parametrize("stored_key", ["b" * 64, None])
def test_a_stored_part_of_another_export_is_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, stored_key: str | None
) -> None:
    ctx = _ctx(tmp_path)
    wanted = "a" * 64

    def fetch(store: Any, prefix: str, target: Path) -> Path:
        assert prefix.endswith(f"_parts/{wanted}")
        _write_part(target, stored_key)
        return target

    monkeypatch.setattr(build_module, "part_dir", lambda c, key: tmp_path / "parts" / key)
    monkeypatch.setattr(dataset_store, "fetch", fetch)
    found = "no part.json" if stored_key is None else "export key bbbbbbbbbbbb"
    with pytest.raises(DatasetError, match=rf"^episode pick_cube/0001: the stored part of "
                       rf"export aaaaaaaaaaaa has {found};") as raised:  # fmt: skip
        build_module._part(ctx, wanted, "pick_cube/0001")
    assert "\n" not in str(raised.value)


def test_the_first_failed_fetch_stops_the_rest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    started: list[str] = []
    lock = threading.Lock()

    def part(ctx: Any, key: str, episode: str) -> Any:
        with lock:
            started.append(key)
        if key == "k1":
            raise DatasetError(f"episode {episode}: no such part")
        time.sleep(1.0 if key == "k0" else 0.1)  # a slow fetch ahead of the failed one
        return key

    monkeypatch.setattr(build_module, "_part", part)
    keys = [f"k{i}" for i in range(40)]
    with pytest.raises(DatasetError, match="episode e1: no such part"):
        build_module._parts(_ctx(tmp_path), keys, [f"e{i}" for i in range(40)])
    # The fetches already running finish; none queued behind them starts (in order, the
    # failure would wait for k0 while the other threads went on through the queue).
    assert len(started) <= 2 * build_module.FETCH_THREADS, started
    assert build_module._parts(_ctx(tmp_path), keys[2:6], ["e"] * 4) == keys[2:6]


def test_two_fetches_of_one_tree_keep_their_staging_apart(tmp_path: Path) -> None:
    store = LocalObjectStore(tmp_path / "store")
    tree = tmp_path / "tree"
    tree.mkdir()
    for name in ("data.parquet", "part.json", "videos/a.mp4"):
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        (tree / name).write_bytes(name.encode() * 100)
    write_manifest(tree, export_key="k")
    dataset_store.upload(store, tree, "p/_parts/k")
    target = tmp_path / "parts" / "k"
    real, calls = store.get_file, [0]

    def get_file(key: str, local_path: Path) -> None:
        calls[0] += 1
        if calls[0] == 2:  # the other fetch of the same part, between two of this one's files
            dataset_store.fetch(store, "p/_parts/k", target)
        real(key, local_path)

    store.get_file = get_file  # type: ignore[method-assign]
    dataset_store.fetch(store, "p/_parts/k", target)
    assert not part_problems(EpisodePart(target, {})), sorted(target.rglob("*"))
    assert sorted(p.name for p in target.parent.iterdir()) == ["k"]  # no staging left
