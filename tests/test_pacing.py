from __future__ import annotations

import numpy as np

from raiden_platform.pacing import DeadlineLoop, period_stats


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
