"""Clocks: every camera has its own; the episode's timestamps are on the reference camera's.

A camera clock is modelled as `camera = host + offset + drift * (host - t0)`, fitted by least
squares to the (host, camera) samples the recorder took. One sample gives the offset only;
several give the drift too. A ZED's clock is host time already (the identity fit).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Int64Array = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class ClockFit:
    """camera_ns = host_ns + offset_ns + drift * (host_ns - t0_host_ns)."""

    t0_host_ns: int
    offset_ns: float
    drift_ppm: float
    samples: int
    max_residual_ns: float

    def to_host(self, camera_ns: npt.ArrayLike) -> Int64Array:
        camera = np.asarray(camera_ns, dtype=np.int64)
        drift = self.drift_ppm * 1e-6
        # Solve camera = host + offset + drift * (host - t0) for host, in offsets from t0 so
        # float64 keeps nanoseconds (absolute epoch ns would lose the last ~8 bits).
        relative = (camera - self.t0_host_ns).astype(np.float64)
        host_relative = (relative - self.offset_ns) / (1.0 + drift)
        return self.t0_host_ns + np.rint(host_relative).astype(np.int64)

    def from_host(self, host_ns: npt.ArrayLike) -> Int64Array:
        host = np.asarray(host_ns, dtype=np.int64)
        relative = (host - self.t0_host_ns).astype(np.float64)
        camera_relative = relative * (1.0 + self.drift_ppm * 1e-6) + self.offset_ns
        return self.t0_host_ns + np.rint(camera_relative).astype(np.int64)

    def describe(self) -> dict[str, float | int]:
        return {"offset_ns": self.offset_ns, "drift_ppm": self.drift_ppm,
                "samples": self.samples, "max_residual_ns": self.max_residual_ns}  # fmt: skip


def host_clock() -> ClockFit:
    """A clock that is host time (the ZED SDK's)."""
    return ClockFit(0, 0.0, 0.0, 0, 0.0)


def fit_clock(samples: Sequence[tuple[int, int]], *, min_span_s: float = 1.0) -> ClockFit:
    """Fit offset (and drift, given samples spanning at least `min_span_s`) to pairs of
    (host_ns, camera_ns)."""
    if not samples:
        raise ValueError("a clock fit needs at least one (host, camera) sample")
    host = np.array([h for h, _ in samples], dtype=np.int64)
    camera = np.array([c for _, c in samples], dtype=np.int64)
    t0 = int(host[0])
    x = (host - t0).astype(np.float64)
    y = (camera - host).astype(np.float64)  # offset over time; its slope is the drift
    if len(samples) >= 2 and x.max() - x.min() >= min_span_s * 1e9:
        slope, intercept = np.polyfit(x, y, 1)
    else:
        slope, intercept = 0.0, float(np.mean(y))
    residual = y - (intercept + slope * x)
    return ClockFit(t0, float(intercept), float(slope * 1e6), len(samples),
                    float(np.max(np.abs(residual))))  # fmt: skip


def to_reference(camera_ns: npt.ArrayLike, source: ClockFit, reference: ClockFit) -> Int64Array:
    """Timestamps on `source`'s clock, expressed on `reference`'s clock (through host time)."""
    return reference.from_host(source.to_host(camera_ns))
