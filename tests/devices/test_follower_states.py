"""The simulated followers' shared state history the sim cameras draw from."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from raiden_platform.devices.sim import follower_states
from raiden_platform.devices.sim.follower_states import (
    MARGIN,
    RECENT,
    RINGS,
    SLOTS,
    FollowerStates,
    FollowerStateWriter,
)


@pytest.fixture
def states() -> Iterator[FollowerStates]:
    block = FollowerStates.create()
    yield block
    block.close()


def test_joints_are_interpolated_at_the_capture_instant(states: FollowerStates) -> None:
    for ring in range(RINGS):
        states.record(ring, 1_000, float(ring))
        states.record(ring, 3_000, float(ring) + 2.0)
    assert np.allclose(states.joints_at(2_000), np.arange(RINGS) + 1.0)
    assert np.allclose(states.joints_at(2_500), np.arange(RINGS) + 1.5)
    # Outside the answers: the nearest one, never extrapolated.
    assert np.allclose(states.joints_at(0), np.arange(RINGS))
    assert np.allclose(states.joints_at(10_000), np.arange(RINGS) + 2.0)


def test_a_motor_that_never_answered_reads_zero(states: FollowerStates) -> None:
    assert np.array_equal(states.joints_at(5), np.zeros(RINGS))
    states.record(3, 100, 0.7)
    expected = np.zeros(RINGS)
    expected[3] = 0.7
    assert np.array_equal(states.joints_at(5), expected)


def test_the_rings_wrap_and_keep_the_newest(states: FollowerStates) -> None:
    """Rings written unevenly (one motor answers twice as often) past their length."""
    for i in range(3 * SLOTS):
        states.record(0, 1_000 * i, float(i))
        if i % 2 == 0:
            states.record(1, 1_000 * i, -float(i))
    newest = 3 * SLOTS - 1
    assert states.joints_at(1_000 * newest - 500)[0] == pytest.approx(newest - 0.5)
    # Ring 1 holds even i only: 250 ns into a 2,000 ns step is an eighth of it.
    assert states.joints_at(1_000 * (newest - 11) + 250)[1] == pytest.approx(-(newest - 11) - 0.25)
    # A late frame, further back than the newest RECENT answers: read further back.
    assert states.joints_at(1_000 * (newest - 5 * RECENT) + 500)[0] == pytest.approx(
        newest - 5 * RECENT + 0.5
    )
    # Older than what a reader may use (the newest SLOTS - MARGIN): the oldest it keeps.
    oldest_kept = newest - (SLOTS - MARGIN) + 1
    assert states.joints_at(0)[0] == pytest.approx(oldest_kept)


def test_another_process_attaches_by_name_and_the_writer_maps_the_gripper(
    states: FollowerStates,
) -> None:
    writer = FollowerStateWriter(states, "right", gripper_rad=(-2.5, 0.0))
    writer.record(2, 10, 0.4)  # right arm, joint 2: ring 7 + 1
    writer.record(7, 10, -0.5)  # the gripper at 80 % open
    writer.record(8, 10, 9.9)  # not a follower motor: ignored
    other = FollowerStates.attach(states.name)
    try:
        joints = other.joints_at(10)
    finally:
        other.close()
    assert joints[8] == pytest.approx(0.4) and joints[13] == pytest.approx(0.8)
    assert np.count_nonzero(joints) == 2


def test_host_times_a_nanosecond_apart_are_told_apart(states: FollowerStates) -> None:
    """Real host times (~1.8e18 ns): as float64 they would be 256 ns apart."""
    now = time.time_ns()
    states.record(0, now, 0.3)
    states.record(0, now + 1, 1.2)
    assert states.joints_at(now + 1)[0] == 1.2 and states.joints_at(now)[0] == 0.3


def test_a_frame_due_now_waits_for_the_next_cycle_but_not_for_a_stopped_arm(
    states: FollowerStates, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Room for the writer thread on a loaded machine: it must answer within the wait.
    monkeypatch.setattr(follower_states, "MAX_WAIT_S", 2.0)
    now = time.time_ns()
    states.record(0, now - 2_000_000, 0.0)
    states.record(0, now, 1.0)
    states.record(7, now - 10**9, 5.0)  # the other arm stopped a second ago: not waited for

    def answer() -> None:
        time.sleep(0.01)
        states.record(0, now + 8_000_000, 3.0)

    writer = threading.Thread(target=answer)
    writer.start()
    began = time.monotonic()
    joints = states.captured_at(now + 4_000_000)  # after the last answer: wait for the next
    writer.join()
    assert 0.005 < time.monotonic() - began < 2.0 and states.timeouts == 0
    assert joints[0] == pytest.approx(2.0) and joints[7] == 5.0
    assert states.held_captures == 1  # the stopped arm is drawn at its last answer
    # Nothing cycling any more (IDLE_NS after the last answer): no wait, the last answers.
    time.sleep(0.06)
    began = time.monotonic()
    assert states.captured_at(time.time_ns() + 10**9)[0] == 3.0
    assert time.monotonic() - began < 1.0 and states.timeouts == 0  # not the 2 s wait


def test_a_capture_that_gives_up_waiting_is_counted(states: FollowerStates,
                                                    monkeypatch: pytest.MonkeyPatch
                                                    ) -> None:  # fmt: skip
    """A cycling motor that does not answer past the instant within MAX_WAIT_S: the frame is
    drawn with its last answer, and counted as a timeout and as held."""
    monkeypatch.setattr(follower_states, "MAX_WAIT_S", 0.005)
    now = time.time_ns()
    for ring in range(RINGS):
        states.record(ring, now, 1.0)
    assert states.wait_past(now) and states.held_captures == 0
    assert states.captured_at(now + 20_000_000)[0] == 1.0
    assert states.timeouts == 1 and states.held_captures == 1
    assert not states.answered_past(now + 1)
