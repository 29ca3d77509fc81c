"""The gap rule: where each real frame goes on LeRobot's time axis, which reads row k as time
k/fps from the episode's start.

Our rows are the reference camera's real frames (jitter, drift, and slots the DROP policy
removed where a camera missed). Export row k is the nominal slot k/fps after the episode's
first frame, and each source row goes to its nearest slot, but never to or before the slot
of the row before it. A slot no source row lands in repeats the previous row, frames and
joints alike, and is flagged in `observation.filled`: in a steady stream that is a gap over
1.5 periods (one filled row for a gap of 2 periods), and on a camera slower than its nominal
rate, one row whenever the drift has added up to half a period. Nothing is dropped. The
largest |real - k/fps| over the rows that are not filled is recorded with the release, and
the real capture time of every camera's frame is exported beside it
(`observation.capture_time_ns.<camera>`), so the truth survives.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Int64Array = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Timeline:
    source: Int64Array  # per export row, the source row it shows
    filled: npt.NDArray[np.bool_]  # the row repeats an earlier source row
    max_error_ns: int  # largest |t_real - t_0 - k/fps| over rows that are not filled

    @property
    def length(self) -> int:
        return len(self.source)


def build_timeline(grid_ns: Int64Array, fps: int) -> Timeline:
    if len(grid_ns) == 0:
        return Timeline(np.zeros(0, np.int64), np.zeros(0, bool), 0)
    period = 1e9 / fps
    offsets = (grid_ns - grid_ns[0]).astype(np.float64)
    rows = np.empty(len(grid_ns), dtype=np.int64)
    previous = -1
    for j, offset in enumerate(offsets):
        previous = rows[j] = max(previous + 1, int(np.floor(offset / period + 0.5)))
    length = int(rows[-1]) + 1
    source = np.searchsorted(rows, np.arange(length), side="right") - 1
    filled = np.ones(length, dtype=bool)
    filled[rows] = False
    errors = np.abs(offsets - rows * period)
    return Timeline(source.astype(np.int64), filled, round(float(errors.max())))


def build_kept_timeline(
    grid_ns: Int64Array, fps: int, keep_ranges: Sequence[tuple[int, int]] | None
) -> Timeline:
    """The timeline of the frames review keeps: each keep-range `[start, stop)` on its own
    time axis (the gap rule inside it), the ranges' rows one after the other, so a cut adds
    no filled rows; `source` holds frame numbers of the whole episode. Where one range ends
    and the next begins, frame_index runs on while the capture times jump: the cut is visible
    in `observation.capture_time_ns.<camera>`. None keeps every frame."""
    if keep_ranges is None:
        return build_timeline(grid_ns, fps)
    pieces = [
        (start, build_timeline(grid_ns[start : min(stop, len(grid_ns))], fps))
        for start, stop in keep_ranges
        if start < len(grid_ns)
    ]
    pieces = [(start, t) for start, t in pieces if t.length]
    if not pieces:
        return build_timeline(grid_ns[:0], fps)
    return Timeline(
        np.concatenate([t.source + start for start, t in pieces]).astype(np.int64),
        np.concatenate([t.filled for _, t in pieces]),
        max(t.max_error_ns for _, t in pieces),
    )
