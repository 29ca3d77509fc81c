"""Feature statistics with LeRobot's semantics (`lerobot.datasets.compute_stats`), written
here from its definitions: per episode min, max, mean, std, count and the quantiles q01, q10,
q50, q90, q99 estimated from a 5000-bin histogram; images per channel (shape (C,1,1)) over a
sample of frames (about n^0.75, at least 100 or all), downsampled when 300 px or larger, RGB
divided by 255, depth in its own unit; across episodes, means and variances weighted by
count, min of the lower quantiles and max of the upper ones."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
BINS = 5000

Stats = dict[str, npt.NDArray[Any]]


def _quantile(hist: npt.NDArray[Any], edges: npt.NDArray[Any], target: float) -> float:
    cumulative = np.cumsum(hist)
    at = int(np.searchsorted(cumulative, target))
    if at == 0:
        return float(edges[0])
    if at >= len(cumulative):
        return float(edges[-1])
    before = cumulative[at - 1]
    inside = cumulative[at] - before
    if inside == 0:
        return float(edges[at])
    return float(edges[at] + (target - before) / inside * (edges[at + 1] - edges[at]))


def vector_stats(samples: npt.NDArray[Any]) -> Stats:
    """Stats of (n, d) samples per column; `count` is n."""
    data = samples.reshape(len(samples), -1)
    data = data.astype(np.result_type(data.dtype, np.float32), copy=False)
    n = len(data)
    if n < 2:
        mean = np.mean(data, axis=0)
        stats = {
            "min": np.min(data, axis=0),
            "max": np.max(data, axis=0),
            "mean": mean,
            "std": np.std(data, axis=0),
            "count": np.array([n]),
        }
        return {**stats, **{key: mean.copy() for key in QUANTILE_KEYS}}
    low, high = np.min(data, axis=0), np.max(data, axis=0)
    mean = np.mean(data, axis=0)
    variance = np.mean(data**2, axis=0) - mean**2
    stats = {
        "min": low,
        "max": high,
        "mean": mean,
        "std": np.sqrt(np.maximum(0, variance)),
        "count": np.array([n]),
    }
    columns = []
    for column in range(data.shape[1]):
        edges = np.linspace(low[column] - 1e-10, high[column] + 1e-10, BINS + 1)
        hist, _ = np.histogram(data[:, column], bins=edges)
        columns.append([_quantile(hist, edges, q * n) for q in QUANTILES])
    table = np.array(columns, dtype=mean.dtype)
    for i, key in enumerate(QUANTILE_KEYS):
        stats[key] = table[:, i]
    return stats


def column_stats(values: npt.NDArray[Any]) -> Stats:
    """Stats of a column: (n,) values give shape (1,) stats, (n, d) give (d,)."""
    return vector_stats(values.reshape(len(values), -1))


def sample_indices(length: int) -> list[int]:
    wanted = min(length, 100) if length < 100 else max(100, min(int(length**0.75), 10_000))
    return [int(i) for i in np.round(np.linspace(0, length - 1, wanted)).astype(int)]


def downsample(image: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """(C, H, W) -> every k-th pixel, for images 300 px or larger (to about 150 px)."""
    _, height, width = image.shape
    if max(width, height) < 300:
        return image
    step = int(width / 150) if width > height else int(height / 150)
    return image[:, ::step, ::step]


def image_stats(images: npt.NDArray[Any], *, scale: float) -> Stats:
    """(n, C, H, W) sampled images -> per-channel stats of shape (C, 1, 1), divided by
    `scale` (255 for RGB, 1 for depth); `count` is n."""
    n, channels = images.shape[:2]
    pixels = images.transpose(0, 2, 3, 1).reshape(-1, channels)
    stats = vector_stats(pixels)
    out = {
        key: (value / scale).reshape(channels, 1, 1)
        for key, value in stats.items()
        if key != "count"
    }
    out["count"] = np.array([n])
    return out


def aggregate(per_episode: list[Stats]) -> Stats:
    means = np.stack([s["mean"] for s in per_episode])
    variances = np.stack([s["std"] ** 2 for s in per_episode])
    counts = np.stack([s["count"] for s in per_episode])
    total = counts.sum(axis=0)
    weights = counts.reshape(counts.shape + (1,) * (means.ndim - counts.ndim))
    mean = (means * weights).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * weights).sum(axis=0) / total
    out: Stats = {
        "min": np.min(np.stack([s["min"] for s in per_episode]), axis=0),
        "max": np.max(np.stack([s["max"] for s in per_episode]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for key in QUANTILE_KEYS:
        stacked = np.stack([s[key] for s in per_episode])
        out[key] = stacked.min(axis=0) if int(key[1:]) <= 50 else stacked.max(axis=0)
    return out


def aggregate_all(per_episode: list[dict[str, Stats]]) -> dict[str, Stats]:
    keys = {key for stats in per_episode for key in stats}
    return {key: aggregate([s[key] for s in per_episode if key in s]) for key in sorted(keys)}


def to_json(stats: dict[str, Stats]) -> dict[str, dict[str, Any]]:
    return {
        feature: {key: np.asarray(value).tolist() for key, value in values.items()}
        for feature, values in stats.items()
    }


def from_json(data: dict[str, dict[str, Any]]) -> dict[str, Stats]:
    return {
        feature: {key: np.atleast_1d(np.array(value)) for key, value in values.items()}
        for feature, values in data.items()
    }
