"""A camera's clock read on the host: the latest (host, camera) reading plus the host time
since, never stepping back.

A new reading can put the estimate behind what was already handed out: the child process
that reads the camera clock is niced and may be preempted between its host and camera
readings, so a reading's host time is only known to within half its round trip (measured up
to ~1 ms under load). Stepping back would stamp a robot sample before the previous one, so a
correction backwards is paid off gradually: the estimate runs at 9/10 of host time until it
meets the new reading (1 ms in 10 ms). A correction forwards is taken at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: A step back is paid off at 1/SLEW_DIVISOR of host time.
SLEW_DIVISOR = 10


@dataclass(frozen=True, slots=True)
class _Line:
    host_ns: int
    camera_ns: int
    owed_ns: int = 0  # how far behind the estimate already handed out this reading was
    since_ns: int = 0  # the host time it was adopted

    def at(self, host_ns: int) -> int:
        paid = max(0, host_ns - self.since_ns) // SLEW_DIVISOR
        return self.camera_ns + (host_ns - self.host_ns) + max(0, self.owed_ns - paid)


class ClockEstimate:
    """`now()` is the camera clock now; `update(host_ns, camera_ns)` adopts a reading (the
    first one as it is). Non-decreasing in host time by construction (strictly increasing
    for reads at least 2 ns of host time apart), whatever the readings say; only the host
    clock itself stepping back can make it go back. Before any reading it is host time."""

    def __init__(self, clock: Callable[[], int] = time.time_ns) -> None:
        self._line: _Line | None = None
        self._clock = clock
        self._lock = threading.Lock()

    def now(self) -> int:
        with self._lock:
            now = self._clock()
            return now if self._line is None else self._line.at(now)

    def update(self, host_ns: int, camera_ns: int) -> None:
        with self._lock:
            if self._line is None:
                self._line = _Line(host_ns, camera_ns)
                return
            now = self._clock()
            before = self._line.at(now)
            after = camera_ns + (now - host_ns)
            self._line = _Line(host_ns, camera_ns, max(0, before - after), now)
