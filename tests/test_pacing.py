from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.pacing import DeadlineLoop, host_steal_s, period_stats, steal_since


def _loop_with_ticks(ticks_ns: list[int]) -> DeadlineLoop:
    loop = DeadlineLoop(100.0)
    loop._ticks[: len(ticks_ns)] = ticks_ns  # as if it had run (wait() writes them)
    loop._count = len(ticks_ns)
    return loop


def test_late_periods_are_the_missed_deadlines_the_stats_count() -> None:
    ms = 1_000_000
    # 10 ms periods, then one of 15 ms (not late: 1.5x exactly), one of 16 ms and one of 31 ms.
    ticks = list(np.cumsum([0, 10, 10, 15, 10, 16, 10, 31, 10]) * ms)
    loop = _loop_with_ticks(ticks)
    assert loop.late_periods() == [(ticks[5], 16.0), (ticks[7], 31.0)]
    assert period_stats(np.array(ticks), loop.period_ns).missed_deadlines == 2


def test_no_late_periods_on_time() -> None:
    ticks = [i * 10_000_000 for i in range(50)]
    assert _loop_with_ticks(ticks).late_periods() == []
    assert _loop_with_ticks([]).late_periods() == []


def test_host_steal_is_the_steal_column_of_all_cpus(tmp_path: Path) -> None:
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice, in clock ticks
    stat.write_text("cpu  57325 5711 11695 162362 1522 0 1134 250 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    assert host_steal_s(stat) == 250 / os.sysconf("SC_CLK_TCK")
    stat.write_text("cpu  1 2 3\n")  # a kernel without the column
    assert host_steal_s(stat) is None
    assert host_steal_s(tmp_path / "missing") is None


def test_steal_since_an_earlier_reading() -> None:
    now = host_steal_s()
    if now is None:
        pytest.skip("this kernel reports no steal time")
    assert steal_since(now) is not None and 0 <= (steal_since(now) or 0) < 5
    assert steal_since(None) is None
