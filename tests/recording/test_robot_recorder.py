from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from raiden_platform.devices.yam_arm import ArmObservation, interpolated
from raiden_platform.recording import robot_recorder
from raiden_platform.recording.joint_stream import JointStream
from raiden_platform.recording.robot_recorder import RobotRecorder


def test_a_clock_reading_that_steps_back_is_stamped_after_the_previous(tmp_path: Path) -> None:
    readings = iter([10, 20, 19, 20, 25, *[30] * 1000])
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder({}, lambda: next(readings), stream, realtime=False)
    stamps = [recorder.sample()[0] for _ in range(5)]
    stream.close()
    assert stamps == [10, 20, 21, 22, 25]  # strictly increasing, as conversion needs
    assert recorder.clock_steps_back == 2 and recorder.largest_step_back_ns == 1
    recorder.start()  # no arms: the loop samples nothing but the (now exhausted) clock
    timing = recorder.stop()
    assert timing.clock_steps_back >= 2 and timing.largest_step_back_ms == 0.0


def _observation(t_ns: int, q: float) -> ArmObservation:
    joints = np.full(6, q)
    return ArmObservation(t_ns, joints, joints * 2, joints * 3, None, None, None, None,
                          np.full(6, 30.0))  # fmt: skip


class FakeArm:
    """An arm whose joints move at 1 rad/s of host time (q = t_ns / 1e9), observed at
    `stamps` (the last one is its latest feedback)."""

    def __init__(self, *stamps: int) -> None:
        self.history = [_observation(t, t / 1e9) for t in stamps]

    def get_observations(self) -> ArmObservation:
        return self.history[-1]

    def observation_at(self, t_ns: int) -> ArmObservation:
        after = next((i for i, o in enumerate(self.history) if o.t_ns >= t_ns),
                     len(self.history) - 1)  # fmt: skip
        return interpolated(self.history[max(after - 1, 0)], self.history[after], t_ns)

    def commanded(self) -> np.ndarray:
        return np.zeros(7)


def test_a_sample_is_stamped_when_its_feedback_was_true(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:  # fmt: skip
    """Stamped at the oldest of the arms' latest feedback times, every arm taken at that
    instant; put on the reference clock by its age when the clock was read."""
    host_now = 10_000_000
    monkeypatch.setattr(robot_recorder.time, "time_ns", lambda: host_now)
    camera_minus_host = 5_000_000_000
    arms = {"a": FakeArm(2_000_000, 6_000_000), "b": FakeArm(4_000_000, 8_000_000)}
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder(arms, lambda: host_now + camera_minus_host, stream,  # type: ignore[arg-type]
                             realtime=False)  # fmt: skip
    t_ns, values = recorder.sample()
    assert t_ns == 6_000_000 + camera_minus_host  # arm a's latest: 4 ms old when read
    assert values["a_joint_pos"] == pytest.approx(np.full(6, 0.006))
    assert values["b_joint_pos"] == pytest.approx(np.full(6, 0.006))  # between b's two
    # Arm a's feedback stops (a stalled bus): it is recorded as it was, b's moves the stamp.
    arms["b"].history.append(_observation(12_000_000, 0.012))
    host_now = 13_000_000
    t_ns, values = recorder.sample()
    assert t_ns == 12_000_000 + camera_minus_host
    assert values["a_joint_pos"] == pytest.approx(np.full(6, 0.006))
    assert values["b_joint_pos"] == pytest.approx(np.full(6, 0.012))
    # No arm has anything newer: stamped after the previous one, counted as a stall.
    host_now = 14_000_000
    t_ns, _ = recorder.sample()
    stream.close()
    assert t_ns == 12_000_000 + camera_minus_host + 1
    assert recorder.stalled_samples == 1 and recorder.clock_steps_back == 0
