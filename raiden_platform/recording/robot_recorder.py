"""The robot recorder: every arm's observation and every follower's command at 100 Hz on a
deadline schedule, stamped on the reference camera's clock, streamed to disk as it goes.

A sample is stamped with when its feedback was true, not when the recorder read it: the
arms' control threads cycle on their own (250 Hz, staggered phases), so the latest feedback
is up to a cycle old when the recorder wakes. The stamp is the oldest of the arms' latest
feedback times (dm_bus: the time the reply frames were read off the bus, on the host's
monotonic clock); every arm's state is taken at that instant, interpolated between the two
of its own observations around it (`YamArm.observation_at`, never extrapolated). An arm
whose feedback has not moved since the last sample (its bus stalled) does not hold the
stamp back: its latest is recorded as it is, and counted (`held_samples`); one asked for a
time before its history is clamped to its oldest, and counted (`clamped_samples`). When no
arm has anything new, nothing is recorded (`stalled_ticks`): the gap stays in the data for
conversion's gap check to see. The host time is put on the reference camera's clock by the
age it had when the clock was read.

Keys are `<prefix>_<obs>`, the prefix being the seed recorder's name for the arm
(`follower_l`, `leader_r`; `key_prefixes`), so upstream tools read robot_data.npz as theirs:
joint/gripper observations float64, `<prefix>_joint_pos_7d` and `_joint_cmd` float32 (7,)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.episode import LoopTiming
from raiden_platform.pacing import DeadlineLoop, host_steal_s, steal_since, try_realtime_priority
from raiden_platform.recording.joint_stream import JointStream

logger = logging.getLogger(__name__)


class RobotRecorder:
    def __init__(
        self,
        arms: dict[str, YamArm],
        clock_ns: Callable[[], int],
        stream: JointStream,
        *,
        rate_hz: float = 100.0,
        realtime: bool = True,
        on_failure: Callable[[BaseException], None] | None = None,
        phase_s: float = 0.0,
        key_prefixes: dict[str, str] | None = None,
        host_clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.arms = arms
        #: arm name -> key prefix in robot_data.npz (default: the arm's name).
        self.key_prefixes = {name: (key_prefixes or {}).get(name, name) for name in arms}
        self.clock_ns = clock_ns
        #: The clock the arms' feedback times are on (`ArmObservation.t_ns`: monotonic).
        self.host_clock_ns = host_clock_ns
        self.stream = stream
        self.rate_hz = rate_hz
        self.realtime = realtime
        self.on_failure = on_failure
        self.samples = 0
        self.error: BaseException | None = None
        self.scheduling = "SCHED_OTHER"
        self._loop = DeadlineLoop(rate_hz, phase_s=phase_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="robot-recorder", daemon=True)
        self._steal_at_start: float | None = None
        self._last_t_ns: int | None = None
        self._last_host_ns: int | None = None
        #: Samples whose clock reading was not after the previous one, and the largest such
        #: step back (ns): a camera clock estimate that moves to a better host/camera pair
        #: can step back by a millisecond; the sample is stamped 1 ns after the previous.
        self.clock_steps_back = 0
        self.largest_step_back_ns = 0
        #: Ticks with no sample because no arm had feedback newer than the previous sample's.
        self.stalled_ticks = 0
        #: Per arm: samples recording its latest observation under a newer stamp (it had
        #: nothing as new), and samples clamped to its oldest kept (asked for an older time).
        self.held_samples = dict.fromkeys(arms, 0)
        self.clamped_samples = dict.fromkeys(arms, 0)

    def start(self) -> None:
        self._steal_at_start = host_steal_s()
        self._thread.start()

    def stop(self) -> LoopTiming:
        self._stop.set()
        self._thread.join(timeout=5)
        stats = self._loop.stats()
        return LoopTiming(
            rate_hz=self.rate_hz,
            samples=self.samples,
            period_p50_ms=stats.p50_ms,
            period_p99_ms=stats.p99_ms,
            period_max_ms=stats.max_ms,
            missed_deadlines=stats.missed_deadlines,
            scheduling=self.scheduling,
            host_steal_s=steal_since(self._steal_at_start),
            clock_steps_back=self.clock_steps_back,
            largest_step_back_ms=round(self.largest_step_back_ns / 1e6, 3),
            stalled_ticks=self.stalled_ticks,
            held_samples=dict(self.held_samples),
            clamped_samples=dict(self.clamped_samples),
        )

    def _feedback_time_ns(self, latest: list[int], now_ns: int) -> int | None:
        """The host time a sample is taken at: the oldest of the arms' latest feedback times,
        leaving out arms whose feedback is no newer than the previous sample's (no arms:
        `now_ns`; every arm stalled: None)."""
        last = self._last_host_ns
        fresh = [t for t in latest if last is None or t > last]
        if not fresh and latest:  # every arm's bus stalled since the last sample
            return None
        return min(fresh) if fresh else now_ns

    def sample(self) -> tuple[int, dict[str, np.ndarray]] | None:
        """The next sample, or None (counted in `stalled_ticks`) when no arm has feedback
        newer than the previous sample's: repeating the previous state under a new stamp
        would fake samples and hide the gap."""
        latest = [arm.get_observations().t_ns for arm in self.arms.values()]
        host_now_ns = self.host_clock_ns()
        at_host_ns = self._feedback_time_ns(latest, host_now_ns)
        if at_host_ns is None:
            self.stalled_ticks += 1
            return None
        self._last_host_ns = at_host_ns
        t_ns = self._monotonic(self.clock_ns() - (host_now_ns - at_host_ns))
        values: dict[str, np.ndarray] = {}
        for name, arm in self.arms.items():
            prefix = self.key_prefixes[name]
            observation = arm.observation_at(at_host_ns)
            if observation.t_ns < at_host_ns:
                self.held_samples[name] += 1
            elif observation.t_ns > at_host_ns:
                self.clamped_samples[name] += 1
            for key, array in observation.arrays().items():
                values[f"{prefix}_{key}"] = array
            if observation.gripper_pos is not None:
                values[f"{prefix}_joint_pos_7d"] = np.concatenate(
                    [observation.joint_pos, observation.gripper_pos]
                ).astype(np.float32)
                values[f"{prefix}_joint_cmd"] = arm.commanded().astype(np.float32)
        return t_ns, values

    def _monotonic(self, t_ns: int) -> int:
        last = self._last_t_ns
        if last is not None and t_ns <= last:
            self.clock_steps_back += 1
            self.largest_step_back_ns = max(self.largest_step_back_ns, last - t_ns)
            t_ns = last + 1
        self._last_t_ns = t_ns
        return t_ns

    def _run(self) -> None:
        if self.realtime:
            self.scheduling = try_realtime_priority()
        try:
            while self._loop.wait(self._stop):
                sample = self.sample()
                if sample is not None:
                    self.stream.append(*sample)
                    self.samples += 1
        except BaseException as exc:  # an arm fault or a full disk ends the episode, loudly
            self.error = exc
            logger.error("robot recorder stopped: %s", exc)
            if self.on_failure is not None:
                self.on_failure(exc)
