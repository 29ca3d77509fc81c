"""Teleoperation: a follower mirrors its leader at a fixed rate on a deadline schedule.

Each tick: read the leader, command the follower to the leader's joints (clipped to the joint
limits and to a maximum step per tick) and the gripper from the trigger. If anything in the
loop fails (an arm faults, a bus times out), the thread stops the follower safely (soft
e-stop) and reports the error, so an episode stops instead of leaving a frozen follower.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.pacing import DeadlineLoop, PeriodStats, try_realtime_priority

logger = logging.getLogger(__name__)


class TeleopMode(StrEnum):
    MIRRORING = "mirroring"
    HOLDING = "holding"  # soft e-stop: hold, then home
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class TrackingStats:
    """|follower - leader| over the six joints, max over joints per tick, in radians."""

    samples: int
    mean_rad: float
    p95_rad: float
    max_rad: float


class Teleop:
    def __init__(
        self,
        leader: YamArm,
        follower: YamArm,
        *,
        rate_hz: float = 100.0,
        max_step_rad: float = 0.05,
        soft_estop_hold_s: float = 2.0,
        home_duration_s: float = 2.0,
        on_failure: Callable[[BaseException], None] | None = None,
        realtime: bool = True,
        velocity_feedforward: bool = True,
        phase_s: float = 0.0,
    ) -> None:
        self.leader = leader
        self.follower = follower
        self.max_step_rad = max_step_rad
        self.soft_estop_hold_s = soft_estop_hold_s
        self.home_duration_s = home_duration_s
        self.on_failure = on_failure
        self.realtime = realtime
        self.velocity_feedforward = velocity_feedforward
        self.mode = TeleopMode.STOPPED
        self.error: BaseException | None = None
        #: True once a soft e-stop has taken the follower home.
        self.went_home = False
        self.scheduling = "SCHED_OTHER"
        self._loop = DeadlineLoop(rate_hz, phase_s=phase_s)
        self._stop = threading.Event()
        self._estop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tracking: deque[float] = deque(maxlen=100_000)
        self._last_command: npt.NDArray[np.float64] | None = None

    def start(self) -> None:
        self._last_command = self.follower.commanded()
        self.mode = TeleopMode.MIRRORING
        name = f"teleop-{self.follower.name}"
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop mirroring. A soft e-stop under way first finishes its hold and homing."""
        if not self._estop.is_set():
            self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.soft_estop_hold_s + self.home_duration_s + 2)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
            if self._thread.is_alive():
                logger.warning("teleop %s did not stop", self.follower.name)
        self.mode = TeleopMode.STOPPED

    def soft_estop(self) -> None:
        """Hold the follower where it is for `soft_estop_hold_s`, then take it home."""
        self._estop.set()

    def hard_estop(self) -> None:
        """Stop mirroring and switch the follower's motors off at once."""
        self._stop.set()
        self.follower.emergency_stop()
        self.mode = TeleopMode.STOPPED

    @property
    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        if self.realtime:
            self.scheduling = try_realtime_priority()
        try:
            while self._loop.wait(self._stop):
                if self._estop.is_set():
                    self._hold_then_home()
                    return
                self._tick()
        except BaseException as exc:  # never leave a follower frozen without telling anyone
            self.error = exc
            logger.error("teleop %s -> %s failed: %s", self.leader.name, self.follower.name, exc)
            self._fail_safe()
            if self.on_failure is not None:
                self.on_failure(exc)

    def _tick(self) -> None:
        lead = self.leader.get_observations()
        follow = self.follower.get_observations()
        assert self._last_command is not None
        target = lead.joint_pos
        # Never jump: limit how far the command moves in one tick.
        step = np.clip(target - self._last_command[:6], -self.max_step_rad, self.max_step_rad)
        joints = self._last_command[:6] + step
        trigger = lead.handle.trigger if lead.handle is not None else 0.0
        gripper = float(np.clip(1.0 - trigger, 0.0, 1.0))  # trigger pulled = gripper closed
        # The leader's velocity as feed-forward removes most of the PD gains' lag (kd/kp is
        # 0.06-0.15 s on a YAM); it is dropped while the step limit is clipping.
        velocity = np.where(step == target - self._last_command[:6], lead.joint_vel, 0.0)
        self._last_command = self.follower.command_joint_pos(
            np.concatenate([joints, [gripper]]),
            velocity if self.velocity_feedforward else None,
        )
        self._tracking.append(float(np.max(np.abs(follow.joint_pos - lead.joint_pos))))

    def _fail_safe(self) -> None:
        self.mode = TeleopMode.HOLDING
        try:
            self.follower.command_joint_pos(self.follower.get_observations().joint_pos)
        except Exception as exc:  # the follower itself is gone: switch it off
            logger.error("follower %s unreachable (%s); disabling", self.follower.name, exc)
            self.follower.emergency_stop()
            self.mode = TeleopMode.STOPPED

    def _hold_then_home(self) -> None:
        self.mode = TeleopMode.HOLDING
        self.follower.command_joint_pos(self.follower.get_observations().joint_pos)
        logger.warning("soft e-stop: holding %s for %.1f s", self.follower.name,
                       self.soft_estop_hold_s)  # fmt: skip
        if self._stop.wait(self.soft_estop_hold_s):
            return
        self.follower.home(self.home_duration_s, stop=self._stop)
        self.went_home = not self._stop.is_set()  # a hard e-stop cuts the homing short
        self.mode = TeleopMode.STOPPED

    def loop_stats(self) -> PeriodStats:
        return self._loop.stats()

    def late_periods(self) -> list[tuple[int, float]]:
        """The periods counted as missed deadlines: (monotonic ns of the late tick, ms)."""
        return self._loop.late_periods()

    def tracking(self) -> TrackingStats:
        errors = np.array(self._tracking)
        if errors.size == 0:
            return TrackingStats(0, 0.0, 0.0, 0.0)
        return TrackingStats(
            int(errors.size), float(errors.mean()), float(np.percentile(errors, 95)),
            float(errors.max()),
        )  # fmt: skip
