from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from raiden_platform.conversion.align import MAX_GAP_NS, robot_problems
from raiden_platform.conversion.validation.checks import check_joint_coverage
from raiden_platform.devices.yam_arm import ArmObservation, interpolate
from raiden_platform.episode import LoopTiming
from raiden_platform.recording.joint_stream import JointStream
from raiden_platform.recording.robot_recorder import RobotRecorder


def test_a_clock_reading_that_steps_back_is_stamped_after_the_previous(tmp_path: Path) -> None:
    readings = iter([10, 20, 19, 20, 25, *[30] * 1000])
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder({}, lambda: next(readings), stream, realtime=False)
    stamps = [_sampled(recorder)[0] for _ in range(5)]
    stream.close()
    assert stamps == [10, 20, 21, 22, 25]  # strictly increasing, as conversion needs
    assert recorder.clock_steps_back == 2 and recorder.largest_step_back_ns == 1
    recorder.start()  # no arms: the loop samples nothing but the (now exhausted) clock
    timing = recorder.stop()
    assert timing.clock_steps_back >= 2 and timing.largest_step_back_ms == 0.0


def _sampled(recorder: RobotRecorder) -> tuple[int, dict[str, np.ndarray]]:
    sample = recorder.sample()
    assert sample is not None
    return sample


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
        return interpolate(self.history[max(after - 1, 0)], self.history[after], t_ns)

    def commanded(self) -> np.ndarray:
        return np.zeros(7)


class HostClock:
    """The recorder's host clock, set by the test (no other thread sees it)."""

    def __init__(self, now_ns: int) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


def test_a_sample_is_stamped_when_its_feedback_was_true(tmp_path: Path) -> None:
    """Stamped at the oldest of the arms' latest feedback times, every arm taken at that
    instant; put on the reference clock by its age when the clock was read."""
    host = HostClock(10_000_000)
    camera_minus_host = 5_000_000_000
    arms = {"a": FakeArm(2_000_000, 6_000_000), "b": FakeArm(4_000_000, 8_000_000)}
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder(arms, lambda: host() + camera_minus_host, stream,  # type: ignore[arg-type]
                             realtime=False, host_clock_ns=host)  # fmt: skip
    t_ns, values = _sampled(recorder)
    assert t_ns == 6_000_000 + camera_minus_host  # arm a's latest: 4 ms old when read
    assert values["a_joint_pos"] == pytest.approx(np.full(6, 0.006))
    assert values["b_joint_pos"] == pytest.approx(np.full(6, 0.006))  # between b's two
    assert recorder.held_samples == {"a": 0, "b": 0}
    # Arm a's feedback stops (a stalled bus): it is recorded as it was, b's moves the stamp.
    arms["b"].history.append(_observation(12_000_000, 0.012))
    host.now_ns = 13_000_000
    t_ns, values = _sampled(recorder)
    assert t_ns == 12_000_000 + camera_minus_host
    assert values["a_joint_pos"] == pytest.approx(np.full(6, 0.006))
    assert values["b_joint_pos"] == pytest.approx(np.full(6, 0.012))
    assert recorder.held_samples == {"a": 1, "b": 0}  # a's latest under a newer stamp
    # No arm has anything newer: no sample (it would repeat the last state), counted.
    host.now_ns = 14_000_000
    assert recorder.sample() is None
    stream.close()
    assert recorder.stalled_ticks == 1 and recorder.clock_steps_back == 0
    assert recorder.clamped_samples == {"a": 0, "b": 0}


def test_a_time_before_an_arms_history_is_counted_as_clamped(tmp_path: Path) -> None:
    """Arm b lags: the stamp is its latest, older than anything arm a kept."""
    host = HostClock(20_000_000)
    arms = {"a": FakeArm(15_000_000, 19_000_000), "b": FakeArm(5_000_000, 10_000_000)}
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder(arms, host, stream, realtime=False,  # type: ignore[arg-type]
                             host_clock_ns=host)  # fmt: skip
    t_ns, values = _sampled(recorder)
    stream.close()
    assert t_ns == 10_000_000
    assert values["a_joint_pos"] == pytest.approx(np.full(6, 0.015))  # a's oldest, as it was
    assert recorder.clamped_samples == {"a": 1, "b": 0}
    assert recorder.held_samples == {"a": 0, "b": 0}


class StallingArm(FakeArm):
    """An arm whose feedback follows `host` every 4 ms, except while `stalled`."""

    def __init__(self, host: HostClock) -> None:
        super().__init__(host.now_ns)
        self.host = host
        self.stalled = False

    def get_observations(self) -> ArmObservation:
        if not self.stalled:
            t_ns = self.host.now_ns - self.host.now_ns % 4_000_000
            if t_ns > self.history[-1].t_ns:
                self.history.append(_observation(t_ns, t_ns / 1e9))
        return self.history[-1]


def test_a_stall_of_every_arm_leaves_a_gap_that_conversion_sees(tmp_path: Path) -> None:
    """Both buses stall for 300 ms: nothing is recorded meanwhile, so the recorded times
    keep the gap and conversion's robot gap and joint coverage checks report it."""
    host = HostClock(1_000_000_000)
    arms = {"a": StallingArm(host), "b": StallingArm(host)}
    stream = JointStream(tmp_path / "chunks")
    recorder = RobotRecorder(arms, host, stream, realtime=False,  # type: ignore[arg-type]
                             host_clock_ns=host)  # fmt: skip
    stamps = []
    for tick in range(100):  # 1 s at 100 Hz
        host.now_ns = 1_000_000_000 + tick * 10_000_000
        for arm in arms.values():
            arm.stalled = 30 <= tick < 60
        if (sample := recorder.sample()) is not None:
            stamps.append(sample[0])
    stream.close()
    assert recorder.stalled_ticks == 30 and len(stamps) == 70
    times = np.array(stamps, dtype=np.int64)
    assert np.all(np.diff(times) > 0)
    problems = robot_problems(times, (int(times[0]), int(times[-1])))
    # From the last answer before the stall (1.288 s) to the first after it (1.600 s).
    assert len(problems) == 1 and "312.0 ms gap" in problems[0], problems
    inputs = SimpleNamespace(grid_ns=lambda: times[[0, -1]], robot_timestamps=lambda: times)
    coverage = check_joint_coverage(inputs, 0.99, MAX_GAP_NS)  # type: ignore[arg-type]
    assert not coverage.passed and coverage.measured_value == pytest.approx(1 - 0.312 / 0.988)


def test_loop_timing_of_older_metadata_reads_with_nothing_counted() -> None:
    """metadata.json written before the stall and per-arm counts existed still reads."""
    old = {"rate_hz": 100.0, "samples": 200, "period_p50_ms": 10.0, "period_p99_ms": 10.2,
           "period_max_ms": 11.0, "missed_deadlines": 0, "clock_steps_back": 0}  # fmt: skip
    timing = LoopTiming.model_validate_json(json.dumps(old))
    assert timing.stalled_ticks == 0 and timing.held_samples == {} == timing.clamped_samples
    counted = timing.model_copy(update={"stalled_ticks": 3, "held_samples": {"a": 2}})
    assert LoopTiming.model_validate_json(counted.model_dump_json()) == counted
