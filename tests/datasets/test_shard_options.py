"""Upstream `rd shardify` options on our shards: `--resize-images` (Lanczos, intrinsics
rescaled to the stored image), `--use-depth` (the processed 16-bit PNGs beside the JPEGs) and
`--stats-stride` (every N-th sample feeds stats.json), `--filter-still-samples` (our reading:
both grasp sites within the threshold over the future steps); off, they leave the content key as
it was before they existed."""

from __future__ import annotations

import io
import json
import uuid
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.datasets import writer_version
from raiden_platform.datasets.options import SHARD_OPTIONS_OFF, ExportOptions
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.webdataset import (
    plan_samples,
    read_shard_samples,
    sample_steps,
    verify_shards,
    write_shards,
)
from raiden_platform.db.datasets import SelectedEpisode
from raiden_platform.db.releases import content_key
from raiden_platform.errors import DatasetError
from tests.datasets.conftest import ProcessedSet

JOINTS = "robot__actual__joint_position__left::yam"


def _samples(root: Path) -> dict[str, dict[str, bytes]]:
    out: dict[str, dict[str, bytes]] = {}
    for shard in sorted(root.glob("shard-*.tar")):
        out.update(read_shard_samples(shard))
    return out


def _intrinsics(fields: dict[str, bytes], camera: str) -> np.ndarray:
    with np.load(io.BytesIO(fields["lowdim.npz"])) as npz:
        return np.asarray(npz[f"intrinsics.{camera}"][0], np.float64)


def test_resize_depth_pngs_and_stats_stride(processed_set: ProcessedSet, tmp_path: Path) -> None:
    episode = load_processed(processed_set.processed[0])
    base = ExportOptions(format="webdataset", future_steps=5)
    assert not set(SHARD_OPTIONS_OFF) & set(base.parameters())  # earlier keys unchanged
    options = base.model_copy(update={"resize": (48, 64), "depth_png": True, "stats_stride": 3})
    assert {"resize", "depth_png", "stats_stride"} <= set(options.parameters())
    plain = write_shards([episode], tmp_path / "plain", base, {})
    written = write_shards([episode], tmp_path / "up", options, {})
    assert verify_shards(tmp_path / "up") == [] and written.samples == plain.samples > 3
    before, after = _samples(tmp_path / "plain"), _samples(tmp_path / "up")
    assert set(before) == set(after)
    assert any(c.has_depth for c in episode.cameras)
    for key, fields in after.items():
        anchor = int(json.loads(fields["metadata.json"])["anchor_timestep"])
        for camera in episode.cameras:
            image = cv2.imdecode(np.frombuffer(fields[f"{camera.name}_t0.jpg"], np.uint8), 1)
            assert image.shape == (48, 64, 3)
            old, new = _intrinsics(before[key], camera.name), _intrinsics(fields, camera.name)
            sx, sy = 64 / camera.width, 48 / camera.height
            assert np.isclose(new[0, 0], old[0, 0] * sx) and np.isclose(new[1, 1], old[1, 1] * sy)
            assert np.isclose(new[0, 2], (old[0, 2] + 0.5) * sx - 0.5)
            assert np.isclose(new[1, 2], (old[1, 2] + 0.5) * sy - 0.5)
            depth_field = f"{camera.name}_t0.depth.png"
            if not camera.has_depth:
                assert depth_field not in fields
                continue
            depth = cv2.imdecode(np.frombuffer(fields[depth_field], np.uint8), -1)
            png = cv2.imread(str(episode.depth_file(camera.name, anchor)), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and np.array_equal(depth, png)  # full size, exact
        assert f"{episode.cameras[0].name}_t-1.jpg" in fields
    steps = 1 + 1 + 5
    full = json.loads((tmp_path / "plain/stats.json").read_text())[JOINTS]
    strided = json.loads((tmp_path / "up/stats.json").read_text())[JOINTS]
    assert full["count"] == written.samples * steps
    assert strided["count"] == len(range(0, written.samples, 3)) * steps
    assert strided["per_timestep"]["count"] == len(range(0, written.samples, 3))


def test_still_samples_are_dropped(processed_set: ProcessedSet, tmp_path: Path) -> None:
    episode = load_processed(processed_set.processed[0])
    base = ExportOptions(format="webdataset", future_steps=5, samples_per_shard=1000)
    everything = plan_samples([episode.frames], base)
    # Each window's largest move of either grasp site from the anchor over its future steps,
    # from lowdim.npz's actual_poses (13 values per arm, the position first).
    xyz = np.asarray(episode.lowdim["actual_poses"]).reshape(episode.frames, -1, 13)[..., :3]

    def motion(anchor: int) -> float:
        sample = next(s for s in everything if s.anchor == anchor)
        future = sample_steps(sample, episode.frames, base)[0][base.past_steps + 1 :]
        return float(np.linalg.norm(xyz[future] - xyz[anchor], axis=-1).max())

    moves = {s.anchor: motion(s.anchor) for s in everything}
    threshold = sorted(moves.values())[len(moves) // 2]
    assert min(moves.values()) < threshold  # some windows are still at this threshold
    options = base.model_copy(update={"still_threshold_m": threshold})
    assert options.parameters()["still_threshold_m"] == threshold
    written = write_shards([episode], tmp_path / "s", options, {})
    kept = {
        json.loads(f["metadata.json"])["anchor_timestep"] for f in _samples(tmp_path / "s").values()
    }
    assert kept == {a for a, m in moves.items() if m >= threshold}
    assert 0 < written.samples < len(everything)
    meta = json.loads((tmp_path / "s/processing_metadata.json").read_text())
    assert meta["still_samples_dropped"] == len(everything) - written.samples
    stiller = base.model_copy(update={"still_threshold_m": max(moves.values()) + 1.0})
    with pytest.raises(DatasetError, match=r"every one of the .* samples is still"):
        write_shards([episode], tmp_path / "all", stiller, {})
    assert not (tmp_path / "all").exists()


def test_resized_intrinsics_follow_the_stored_png(
    processed_set: ProcessedSet, tmp_path: Path
) -> None:
    """cameras.json's width and height are not what the K is rescaled from: the PNG is."""
    episode = load_processed(processed_set.processed[0])
    claimed = [replace(c, width=2 * c.width, height=3 * c.height) for c in episode.cameras]
    options = ExportOptions(format="webdataset", future_steps=5, resize=(48, 64))
    write_shards([episode], tmp_path / "true", options, {})
    write_shards([replace(episode, cameras=claimed)], tmp_path / "off", options, {})
    true, off = _samples(tmp_path / "true"), _samples(tmp_path / "off")
    assert set(true) == set(off)
    for key, fields in off.items():
        for camera in episode.cameras:
            assert np.allclose(
                _intrinsics(fields, camera.name), _intrinsics(true[key], camera.name)
            )


def test_content_keys_with_the_options_off_are_those_of_earlier_releases() -> None:
    """The digests releases built before the shard options existed have (computed at
    cf6342d): a change that alters them makes every existing release out of date."""
    episode = SelectedEpisode(uuid.UUID(int=1), "pick_cube", "pick", 0, "rig", "p/x", "c" * 64)
    pinned = {
        "lerobot": "9082a20f5364654b2c7f8f8e038e03f5b172021a9c97e5005d0ede7b0e7a6913",
        "webdataset": "88edba5757bb0d52c83fcc38c0512cb34c12411ab6831a7fa85ce242c5270d08",
    }
    for fmt, digest in pinned.items():
        parameters = ExportOptions.model_validate({"format": fmt}).parameters()
        assert content_key(fmt, parameters, writer_version(fmt), [episode]) == digest, fmt
