"""stats.json of a WebDataset shard set, as upstream's `rd shardify` keeps it (upstream study
§8.1): per float lowdim key, Welford mean/std/min/max over every sample and step and per window
step, and percentiles 1/2/5/95/98/99 from a reservoir; masks, intrinsics, extrinsics and our
frame times left out.

    "<key>": {"mean", "std", "min", "max": [D],            every sample and step
              "count": samples x steps,
              "per_timestep": {"mean", "std", "min", "max": [T][D], "count": samples},
              "p1", "p2", "p5", "p95", "p98", "p99": [D],  from the reservoir
              "percentile_sample_count": rows in the reservoir}

Unlike upstream, the reservoir is seeded (per key, from the export's seed and the key's name)
and every kept sample feeds the statistics (upstream: every `stats_stride`-th), so a rerun
gives the same bytes. std is the population std; percentiles are numpy's linear ones.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
import numpy.typing as npt

#: Arrays of a sample that statistics leave out (as upstream: masks, intrinsics, extrinsics;
#: and our frame times).
NOT_IN_STATS = ("past_mask", "future_mask", "capture_time_ns.", "intrinsics.", "extrinsics.")
PERCENTILES = (1, 2, 5, 95, 98, 99)
RESERVOIR_ROWS = 50_000  # upstream's reservoir size

Float64Array = npt.NDArray[np.float64]


class _Welford:
    """Running count, mean, M2, min and max of rows of shape `shape`, merged batch by batch
    (Chan et al.'s combination of Welford's updates)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.count = 0
        self.mean: Float64Array = np.zeros(shape)
        self.m2: Float64Array = np.zeros(shape)
        self.low: Float64Array = np.full(shape, np.inf)
        self.high: Float64Array = np.full(shape, -np.inf)

    def add(self, batch: Float64Array) -> None:
        """`batch`: (n, *shape)."""
        n = len(batch)
        mean = batch.mean(0)
        delta = mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + ((batch - mean) ** 2).sum(0) + delta**2 * (self.count * n / total)
        self.count = total
        self.low = np.minimum(self.low, batch.min(0))
        self.high = np.maximum(self.high, batch.max(0))

    def result(self) -> dict[str, Any]:
        std = np.sqrt(np.maximum(self.m2 / self.count, 0.0))
        return {"mean": self.mean.tolist(), "std": std.tolist(), "min": self.low.tolist(),
                "max": self.high.tolist(), "count": self.count}  # fmt: skip


class _Reservoir:
    """A uniform sample of at most `rows` rows (Algorithm R), seeded."""

    def __init__(self, rows: int, seed: int, key: str, width: int) -> None:
        self.rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
        self.rows: Float64Array = np.empty((rows, width))
        self.seen = 0

    def add(self, batch: Float64Array) -> None:
        capacity = len(self.rows)
        fill = max(0, min(capacity - self.seen, len(batch)))
        self.rows[self.seen : self.seen + fill] = batch[:fill]
        self.seen += fill
        rest = batch[fill:]
        if not len(rest):
            return
        # Row i of the rest replaces slot j ~ U[0, seen + i] when j < capacity (Algorithm R).
        slots = self.rng.integers(0, self.seen + 1 + np.arange(len(rest)))
        for i in np.flatnonzero(slots < capacity):  # in order: a later row wins a slot
            self.rows[slots[i]] = rest[i]
        self.seen += len(rest)

    def result(self) -> dict[str, Any]:
        kept = self.rows[: min(self.seen, len(self.rows))]
        values = np.percentile(kept, PERCENTILES, axis=0)
        out: dict[str, Any] = {
            f"p{p}": v.tolist() for p, v in zip(PERCENTILES, values, strict=True)
        }
        return out | {"percentile_sample_count": len(kept)}


class LowdimStats:
    """stats.json of the samples, in the order they are added (so a rerun gives the same
    bytes): every float key not in NOT_IN_STATS, each (T, D) or (T,)."""

    def __init__(self, seed: int = 0, reservoir_rows: int = RESERVOIR_ROWS) -> None:
        self._seed, self._rows = seed, reservoir_rows
        self._keys: dict[str, tuple[_Welford, _Welford, _Reservoir]] = {}

    def add(self, arrays: dict[str, npt.NDArray[Any]]) -> None:
        for key, array in arrays.items():
            if key.startswith(NOT_IN_STATS) or array.dtype.kind != "f":
                continue
            values = array.reshape(len(array), -1).astype(np.float64)  # (T, D)
            entry = self._keys.get(key)
            if entry is None:
                width = values.shape[1]
                entry = (_Welford((width,)), _Welford(values.shape),
                         _Reservoir(self._rows, self._seed, key, width))  # fmt: skip
                self._keys[key] = entry
            overall, per_step, reservoir = entry
            overall.add(values)
            per_step.add(values[None])
            reservoir.add(values)

    def result(self) -> dict[str, dict[str, Any]]:
        out = {}
        for key, (overall, per_step, reservoir) in sorted(self._keys.items()):
            out[key] = overall.result() | {"per_timestep": per_step.result()} | reservoir.result()
        return out
