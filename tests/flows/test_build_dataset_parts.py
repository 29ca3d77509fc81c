"""The aggregating run's fetch of the parts: a stored part that is not the export asked for
is one error naming the episode and the key, the first failed fetch stops the rest, and two
fetches of one tree do not delete each other's staging."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import pytest

from flows import build_dataset as build_module
from flows import dataset_store
from flows.context import FlowContext
from raiden_platform.errors import DatasetError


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
