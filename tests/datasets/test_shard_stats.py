"""stats.json of a shard set as upstream keeps it: Welford global and per-step moments and
extremes, seeded reservoir percentiles, counts; masks and camera matrices left out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.shard_stats import LowdimStats
from raiden_platform.datasets.webdataset import write_shards
from tests.datasets.conftest import ProcessedSet


def _samples(n: int, steps: int = 5, seed: int = 3) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(steps, 2)) * [1, 10] + [0, 100]).astype(np.float32) for _ in range(n)]


def test_global_and_per_timestep_moments_match_numpy() -> None:
    samples = _samples(40)
    stats = LowdimStats(seed=0)
    for s in samples:
        stats.add({"x": s, "past_mask": np.ones(5, bool), "intrinsics.cam": np.eye(3)[None]})
    result = stats.result()
    assert set(result) == {"x"}
    data = np.stack(samples).astype(np.float64)  # (samples, T, D)
    flat = data.reshape(-1, 2)
    x = result["x"]
    assert x["count"] == 200 and x["per_timestep"]["count"] == 40
    assert np.allclose(x["mean"], flat.mean(0)) and np.allclose(x["std"], flat.std(0))
    assert x["min"] == flat.min(0).tolist() and x["max"] == flat.max(0).tolist()
    step = x["per_timestep"]
    assert np.array(step["mean"]).shape == (5, 2)
    assert np.allclose(step["mean"], data.mean(0)) and np.allclose(step["std"], data.std(0))
    assert step["min"] == data.min(0).tolist() and step["max"] == data.max(0).tolist()
    # Every row fits the reservoir: the percentiles are the exact ones.
    assert x["percentile_sample_count"] == 200
    for p in (1, 2, 5, 95, 98, 99):
        assert np.allclose(x[f"p{p}"], np.percentile(flat, p, axis=0))


def test_reservoir_is_seeded_and_bounded() -> None:
    samples = _samples(400)  # 2000 rows into 300

    def run(seed: int) -> dict[str, object]:
        stats = LowdimStats(seed=seed, reservoir_rows=300)
        for s in samples:
            stats.add({"x": s})
        return stats.result()["x"]

    a, b, other = run(0), run(0), run(1)
    assert a == b and a["percentile_sample_count"] == 300
    assert a["p5"] != other["p5"]
    flat = np.stack(samples).reshape(-1, 2).astype(np.float64)
    for p in (5, 95):  # a uniform sample: near the true percentiles
        spread = np.percentile(flat, 75, axis=0) - np.percentile(flat, 25, axis=0)
        assert np.all(np.abs(np.array(a[f"p{p}"]) - np.percentile(flat, p, axis=0)) < spread / 3)


def test_shard_stats_json_has_upstreams_fields(processed_set: ProcessedSet, tmp_path: Path) -> None:
    episodes = [load_processed(p) for p in processed_set.processed]
    options = ExportOptions(format="webdataset", future_steps=4)
    written = write_shards(episodes, tmp_path, options, {})
    stats = json.loads((tmp_path / "stats.json").read_text())
    joints = stats["robot__actual__joint_position__left::yam"]
    assert (
        joints["count"] == written.samples * 6
        and joints["per_timestep"]["count"] == written.samples
    )
    assert np.array(joints["per_timestep"]["mean"]).shape == (6, 7)
    assert joints["percentile_sample_count"] == min(written.samples * 6, 50_000)
    assert np.all(np.array(joints["p1"]) <= np.array(joints["p99"]))
    assert not any(
        k.endswith("_mask") or k.startswith(("intrinsics.", "extrinsics.")) for k in stats
    )
