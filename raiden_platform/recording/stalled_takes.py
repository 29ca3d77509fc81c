"""Takes a stall of the machine spoiled, found right after they commit, so that `raiden demo`
can record them again instead of handing the converter an episode it must refuse.

A virtual machine can stop for 100 ms or more (the hypervisor's steal time, see
docs/benchmarks.md). The recorder then leaves a gap in the joints longer than the
converter's limit (`max_robot_gap_ms`: joints are never interpolated across it), or a camera
loses more frames than validation allows. On a real rig such a take is a bad take, and the
operator records it again; on the simulated rig the demo does the same, on the same limits.
The check reads only what the take committed (robot timestamps, the cameras' lost frames).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raiden_platform import episode as layout
from raiden_platform.episode import RawMetadata
from raiden_platform.recording.after_commit import CommittedEpisode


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
