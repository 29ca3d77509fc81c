"""The camera clock read on the host never steps back: a reading behind what was handed out
is slewed in (9/10 of host time until it meets), one ahead is taken at once."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator

import pytest

from raiden_platform.devices.camera_process import CameraProcess
from raiden_platform.devices.clock_estimate import ClockEstimate
from raiden_platform.devices.config import SimCameraConfig

MS = 1_000_000


class FakeHost:
    def __init__(self) -> None:
        self.ns = 10_000 * MS

    def __call__(self) -> int:
        return self.ns


def test_a_reading_behind_is_slewed_in_and_one_ahead_taken_at_once() -> None:
    host = FakeHost()
    clock = ClockEstimate(host)
    assert clock.now() == host.ns  # no reading yet: host time
    clock.update(host.ns, 500 * MS)  # the first reading is adopted as it is
    host.ns += 400 * MS
    assert clock.now() == 900 * MS
    before = clock.now()
    clock.update(host.ns - 2 * MS, 900 * MS - 3 * MS)  # says the clock is 1 ms behind
    assert clock.now() == before
    readings = []
    for _ in range(30):
        host.ns += 1 * MS
        readings.append(clock.now())
    assert all(b - a >= 0.9 * MS for a, b in itertools.pairwise([before, *readings]))
    assert readings[-1] == 900 * MS + 30 * MS - 1 * MS  # met the new reading after 10 ms
    clock.update(host.ns, readings[-1] + 5 * MS)  # 5 ms ahead: taken at once
    assert clock.now() == readings[-1] + 5 * MS


def test_no_sequence_of_readings_makes_it_go_back() -> None:
    host = FakeHost()
    clock = ClockEstimate(host)
    clock.update(host.ns, 0)
    last = clock.now()
    for step in range(2000):  # readings scattered +-3 ms around the truth, reads 0-2.5 ms apart
        host.ns += (step * 7919) % 2_500_000
        if step % 3 == 0:
            clock.update(host.ns, host.ns - 10_000 * MS + ((step * 104729) % (6 * MS)) - 3 * MS)
        now = clock.now()
        assert now >= last
        last = now


@pytest.fixture
def proxy() -> Iterator[CameraProcess]:
    config = SimCameraConfig(name="scene", role="scene", serial="sim-clock")  # type: ignore[call-arg]
    yield CameraProcess(config)


def test_the_camera_proxy_does_not_step_back_on_a_refresh(
    proxy: CameraProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The child's readings scatter by half a round trip; a refresh 50 ms behind used to
    step the proxy's clock (the robot's timestamps) back by as much."""
    start = time.time_ns()
    readings = iter([(start, 7_000 * MS), (start, 7_000 * MS - 50 * MS)])
    monkeypatch.setattr(proxy, "_call", lambda command, *a, **k: next(readings))
    proxy._refresh_offset()
    before = proxy.timestamp_ns()
    proxy._refresh_offset()
    after = proxy.timestamp_ns()
    assert after >= before
    assert after - before < 10 * MS
