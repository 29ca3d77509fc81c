"""Takes a stall of the machine spoiled, found right after they commit, so that `raiden demo`
can record them again instead of handing the converter an episode it must refuse.

A virtual machine can stop for 100 ms or more (the hypervisor's steal time, see
docs/benchmarks.md). The recorder then leaves a gap in the joints longer than the
converter's limit (`max_robot_gap_ms`: joints are never interpolated across it), or a camera
loses more frames than validation allows, or a camera stalled at the end of the take stops
with its last frames undelivered. On a real rig such a take is a bad take, and the operator
records it again; on the simulated rig the demo does the same, on the same limits.

The check reads only what the take committed (robot timestamps, the cameras' lost frames,
their first and last frames and clock samples). From those it also finds the window the
converter syncs in: where every camera and the joints all have data (conversion/sync.py),
on the reference camera's clock. A take whose window is under half of its joints' span is
spoiled: the converter needs two grid times in it, and a take that kept less than half of
itself is not the take that was asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raiden_platform import episode as layout
from raiden_platform.clocks import ClockFit, fit_clock, host_clock, to_reference
from raiden_platform.episode import RawMetadata
from raiden_platform.recording.after_commit import CommittedEpisode

#: The least share of the joints' span in which every camera and the joints all have data.
MIN_WINDOW_SHARE = 0.5
#: Grid times the converter's output needs (validation refuses fewer).
MIN_GRID_TIMES = 2


def _clock(metadata: RawMetadata, camera: str) -> ClockFit:
    """The camera's clock fitted to host time as the converter fits it; host time when the
    take holds no samples for it (a ZED's clock is host time)."""
    samples = metadata.clock_offset_samples.get(camera)
    return fit_clock([(int(h), int(c)) for h, c in samples]) if samples else host_clock()


def on_reference_clock(metadata: RawMetadata, camera: str, camera_ns: int) -> int:
    """A time on `camera`'s clock as a time on the reference camera's, through host time."""
    reference = _clock(metadata, metadata.reference_camera)
    return int(to_reference([camera_ns], _clock(metadata, camera), reference)[0])


def common_window_ns(metadata: RawMetadata, robot_ns: np.ndarray) -> tuple[int, int] | None:
    """Where every camera and the joints all have data, on the reference camera's clock (as
    the converter's sync finds it); None for a take that did not record its cameras' first
    and last frames (before 2026-12-18), or whose joints or cameras hold no span at all
    (`missing_data` names those)."""
    spans = metadata.camera_frame_span_ns
    if not spans or len(robot_ns) < 2 or any(c not in spans for c in metadata.cameras):
        return None
    starts, ends = [int(robot_ns[0])], [int(robot_ns[-1])]
    for camera in metadata.cameras:
        first, last = spans[camera]
        starts.append(on_reference_clock(metadata, camera, first))
        ends.append(on_reference_clock(metadata, camera, last))
    return max(starts), min(ends)


def missing_data(metadata: RawMetadata, robot_ns: np.ndarray) -> list[str]:
    """What a take recorded nothing of: joints (fewer than two samples) or, for a take that
    records its cameras' spans, a camera without one (it delivered no frame)."""
    found = [] if len(robot_ns) >= 2 else [f"{len(robot_ns)} joint sample(s)"]
    if metadata.camera_frame_span_ns:  # an older take records no spans at all
        found += [f"no frames from {camera}" for camera in metadata.cameras
                  if camera not in metadata.camera_frame_span_ns]  # fmt: skip
    return found


def _window_problem(metadata: RawMetadata, robot_ns: np.ndarray) -> str | None:
    window = common_window_ns(metadata, robot_ns)
    if window is None:
        return None
    length_ns, joints_ns = window[1] - window[0], int(robot_ns[-1]) - int(robot_ns[0])
    period_ns = 1e9 / metadata.fps(metadata.reference_camera)
    need_ns = max(MIN_WINDOW_SHARE * joints_ns, MIN_GRID_TIMES * period_ns)
    if length_ns >= need_ns:
        return None
    return (f"its cameras and joints all have data for {max(length_ns, 0) / 1e6:.0f} ms of its "
            f"{joints_ns / 1e6:.0f} ms of joints (need {need_ns / 1e6:.0f} ms)")  # fmt: skip


def stall_problems(directory: Path, max_gap_ms: float, max_lost_frames: int) -> list[str]:
    """What a stall did to the committed take in `directory` (empty when nothing did)."""
    problems = []
    with (directory / layout.ROBOT_DATA_FILE).open("rb") as handle, \
            np.load(handle, allow_pickle=False) as robot:  # fmt: skip
        times = np.asarray(robot["timestamps"], dtype=np.int64)
    if len(times) > 1 and (gap_ms := float(np.diff(times).max()) / 1e6) > max_gap_ms:
        problems.append(f"a {gap_ms:.0f} ms gap in its joints (limit {max_gap_ms:g} ms)")
    metadata = RawMetadata.model_validate_json((directory / layout.METADATA_FILE).read_text())
    for camera, lost in sorted(metadata.grab_errors.items()):
        if lost > max_lost_frames:
            problems.append(f"{camera} lost {lost} frames (limit {max_lost_frames})")
    problems += missing_data(metadata, times)
    if (window := _window_problem(metadata, times)) is not None:
        problems.append(window)
    return problems


@dataclass
class Retakes:
    """An after-commit hook: a take a stall spoiled asks `add_take` for one more, up to
    `limit` retakes in all; `stalled` keeps the spoiled ones with their problems."""

    max_gap_ms: float
    max_lost_frames: int
    limit: int
    add_take: Callable[[], None]
    on_event: Callable[[str], None] = lambda message: None
    stalled: dict[CommittedEpisode, list[str]] = field(default_factory=dict)

    def __call__(self, take: CommittedEpisode) -> None:
        problems = stall_problems(take.directory, self.max_gap_ms, self.max_lost_frames)
        if not problems or len(self.stalled) >= self.limit:
            return
        self.stalled[take] = problems
        self.add_take()
        self.on_event(f"{take.task}/{take.index:04d}: {'; '.join(problems)} (the machine "
                      "stalled while it recorded); recording it again")  # fmt: skip
