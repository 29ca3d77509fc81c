"""Fixed-rate loops on a deadline schedule, and their timing statistics.

The next deadline is always the previous deadline plus the period, so a loop never drifts
the way `sleep(period - elapsed)` does. Used by the arm control threads, teleoperation and
the robot recorder.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0005
PROC_STAT = Path("/proc/stat")
#: For threads that take the GIL briefly beside the 100 Hz loops (pose publishers, the joint
#: writer). Below every loop, but real-time: a GIL holder on SCHED_OTHER can be preempted by
#: the cameras' processes for milliseconds while every loop waits for the lock.
HELPER_PRIORITY = 20


@dataclass(frozen=True, slots=True)
class PeriodStats:
    """Periods between consecutive loop starts, in milliseconds."""

    ticks: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    missed_deadlines: int
    jitter_p99_ms: float  # p99 of |period - nominal|

    def to_json(self) -> dict[str, float | int]:
        return {
            "ticks": self.ticks, "p50_ms": self.p50_ms, "p99_ms": self.p99_ms,
            "max_ms": self.max_ms, "missed_deadlines": self.missed_deadlines,
            "jitter_p99_ms": self.jitter_p99_ms,
        }  # fmt: skip


class DeadlineLoop:
    """Call `wait()` at the top of each iteration; it returns when the next deadline comes.

    A deadline already passed by more than a period counts as missed, and the schedule skips
    ahead instead of running a burst of late iterations.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        phase_s: float = 0.0,
        keep_ticks: int = 100_000,
        spin_s: float = 0.0,
    ) -> None:
        """Deadlines fall on a grid shared by every loop in the process: multiples of the
        period plus `phase_s`. Loops given different phases take turns instead of all waking
        at once and queueing for the GIL.

        `spin_s`: sleep until this close to the deadline, then busy-wait. time.sleep
        overshoots by ~50-100 us; spinning removes that but burns CPU and, in Python, holds
        the GIL, so it is off by default."""
        self.period_ns = round(1e9 / rate_hz)
        self.phase_ns = round(phase_s * 1e9) % self.period_ns
        self.spin_s = spin_s
        self._next_ns: int | None = None
        self.missed = 0
        self._ticks = np.zeros(keep_ticks, dtype=np.int64)
        self._count = 0

    def wait(self, stop: threading.Event | None = None) -> bool:
        """Sleep until the next deadline. False if `stop` was set meanwhile."""
        now = time.monotonic_ns()
        if self._next_ns is None:
            periods = -(-(now - self.phase_ns) // self.period_ns)  # ceiling division
            self._next_ns = periods * self.period_ns + self.phase_ns
        else:
            self._next_ns += self.period_ns
            late = now - self._next_ns
            if late > self.period_ns:
                skipped = late // self.period_ns
                self.missed += int(skipped)
                self._next_ns += skipped * self.period_ns
        while True:
            remaining = (self._next_ns - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                break
            if remaining > self.spin_s:
                if stop is not None:
                    if stop.wait(remaining - self.spin_s):
                        return False
                else:
                    time.sleep(remaining - self.spin_s)
        if stop is not None and stop.is_set():
            return False
        # A ring: the statistics cover the most recent `keep_ticks` iterations.
        self._ticks[self._count % len(self._ticks)] = time.monotonic_ns()
        self._count += 1
        return True

    def tick_times_ns(self) -> np.ndarray:
        """Start times of the kept iterations, oldest first."""
        if self._count <= len(self._ticks):
            return self._ticks[: self._count].copy()
        split = self._count % len(self._ticks)
        return np.concatenate([self._ticks[split:], self._ticks[:split]])

    def stats(self) -> PeriodStats:
        return period_stats(self.tick_times_ns(), self.period_ns, self.missed)

    def late_periods(self) -> list[tuple[int, float]]:
        """(monotonic ns of the late tick, period in ms) for each period `stats` counts as a
        missed deadline; the clock is system-wide, so other processes can be matched to it."""
        ticks = self.tick_times_ns()
        periods = np.diff(ticks)
        return [(int(ticks[i + 1]), float(periods[i]) / 1e6)
                for i in np.flatnonzero(_is_late(periods, self.period_ns))]  # fmt: skip


def _is_late(periods_ns: np.ndarray, period_ns: int) -> np.ndarray:
    # A period longer than 1.5x nominal means at least one deadline was not met.
    return periods_ns > 1.5 * period_ns


def period_stats(tick_ns: np.ndarray, period_ns: int, missed: int = 0) -> PeriodStats:
    """Statistics of the intervals between consecutive tick times (monotonic ns)."""
    if len(tick_ns) < 2:
        return PeriodStats(len(tick_ns), 0.0, 0.0, 0.0, missed, 0.0)
    periods_ns = np.diff(tick_ns)
    late = int(np.count_nonzero(_is_late(periods_ns, period_ns)))
    periods = periods_ns / 1e6
    nominal = period_ns / 1e6
    return PeriodStats(
        ticks=len(tick_ns),
        p50_ms=float(np.percentile(periods, 50)),
        p99_ms=float(np.percentile(periods, 99)),
        max_ms=float(periods.max()),
        missed_deadlines=max(missed, late),
        jitter_p99_ms=float(np.percentile(np.abs(periods - nominal), 99)),
    )


def prepare_for_control_loops() -> None:
    """Process-wide settings for the 100 Hz loops, applied at the edge (CLI, benchmarks):
    a short GIL switch interval, so a waiting loop gets the GIL sooner, and the objects that
    exist after start-up moved out of the garbage collector's sight (gc.freeze), so a full
    collection cannot pause every thread for tens of milliseconds (19.5 ms measured). No
    gc.collect() first: with the arm loops already running it stalled them for 43 ms."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    gc.freeze()


def try_realtime_priority(priority: int = 50) -> str:
    """Put the calling thread on SCHED_FIFO if allowed; returns the policy in effect, for the
    episode metadata. On a shared 2-core machine this is what holds a 2 ms jitter budget."""
    if priority <= 0:
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError, PermissionError) as exc:
        logger.info("real-time priority not available (%s); staying on SCHED_OTHER", exc)
        return "SCHED_OTHER"
    return f"SCHED_FIFO:{priority}"


def host_steal_s(proc_stat: Path = PROC_STAT) -> float | None:
    """CPU seconds a hypervisor has taken from this machine's virtual CPUs since boot, all
    CPUs summed (the 'steal' column of Linux's /proc/stat); None where it is not reported.
    While it grows the host holds a virtual CPU, and a thread on it cannot run."""
    try:
        with proc_stat.open() as stat:
            fields = stat.readline().split()  # the first line: all CPUs
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def steal_since(start: float | None) -> float | None:
    """Seconds of steal since an earlier host_steal_s() reading (None if either is missing)."""
    now = host_steal_s()
    return None if start is None or now is None else round(now - start, 3)
