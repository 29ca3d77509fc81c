"""YamArm: one YAM arm on one DM motor bus, with its own control thread at the driver rate.

Followers track the latest joint command with PD gains (motor 7 is the gripper, commanded as
0 = closed .. 1 = open). Leaders are moved by a person: their motors get zero stiffness and a
little damping, and the teaching handle is polled every cycle.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.config import ArmConfig, ArmRole, gripper_fraction
from raiden_platform.devices.dm_bus import DmMotorBus
from raiden_platform.errors import DeviceError
from raiden_platform.pacing import DeadlineLoop, PeriodStats, try_realtime_priority

logger = logging.getLogger(__name__)

Vector = npt.NDArray[np.float64]
#: How far back `observation_at` can look (s): the recorder asks for the oldest of the arms'
#: latest feedback times, so an arm must keep what it saw while another lagged behind; a
#: sample older than this is clamped to the oldest kept (the recorder counts those).
HISTORY_S = 0.080


def history_length(control_rate_hz: float) -> int:
    """Observations kept to cover `HISTORY_S` at `control_rate_hz` (and the one before)."""
    return math.ceil(HISTORY_S * control_rate_hz) + 1


@dataclass(frozen=True, slots=True)
class HandleState:
    trigger: float  # 0 released .. 1 pulled
    top_button: bool
    bottom_button: bool


@dataclass(frozen=True, slots=True)
class ArmObservation:
    """One cycle's feedback. `t_ns` is when it was true: the host's monotonic time
    (time.monotonic_ns) the six joints' reply frames were read off the bus, their mean
    (dm_bus `frame_time_ns`)."""

    t_ns: int
    joint_pos: Vector  # (6,)
    joint_vel: Vector
    joint_eff: Vector
    gripper_pos: Vector | None  # (1,), 0 closed .. 1 open; followers only
    gripper_vel: Vector | None
    gripper_eff: Vector | None
    handle: HandleState | None  # leaders only
    rotor_temp_c: Vector  # one per motor

    def arrays(self) -> dict[str, Vector]:
        """The observation keys the recorder stores (`<robot>_<key>`)."""
        out = {"joint_pos": self.joint_pos, "joint_vel": self.joint_vel,
               "joint_eff": self.joint_eff}  # fmt: skip
        if self.gripper_pos is not None:
            assert self.gripper_vel is not None and self.gripper_eff is not None
            out |= {"gripper_pos": self.gripper_pos, "gripper_vel": self.gripper_vel,
                    "gripper_eff": self.gripper_eff}  # fmt: skip
        return out


def interpolate(before: ArmObservation, after: ArmObservation, t_ns: int) -> ArmObservation:
    """The observation at `t_ns` between two of one arm: measured values linearly, the
    handle's buttons and trigger as `before` reported them. Outside the two, the nearer."""
    span = after.t_ns - before.t_ns
    if t_ns <= before.t_ns or span <= 0:
        return before
    if t_ns >= after.t_ns:
        return after
    w = (t_ns - before.t_ns) / span

    def mix(a: Vector, b: Vector) -> Vector:
        return a + (b - a) * w

    def mix_gripper(a: Vector | None, b: Vector | None) -> Vector | None:
        return None if a is None or b is None else mix(a, b)

    return ArmObservation(
        t_ns=t_ns,
        joint_pos=mix(before.joint_pos, after.joint_pos),
        joint_vel=mix(before.joint_vel, after.joint_vel),
        joint_eff=mix(before.joint_eff, after.joint_eff),
        gripper_pos=mix_gripper(before.gripper_pos, after.gripper_pos),
        gripper_vel=mix_gripper(before.gripper_vel, after.gripper_vel),
        gripper_eff=mix_gripper(before.gripper_eff, after.gripper_eff),
        handle=before.handle,
        rotor_temp_c=mix(before.rotor_temp_c, after.rotor_temp_c),
    )


def minimum_jerk(start: Vector, goal: Vector, fraction: float) -> Vector:
    s = min(max(fraction, 0.0), 1.0)
    return start + (goal - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)


class YamArm:
    def __init__(self, config: ArmConfig, bus: DmMotorBus, *, phase_s: float = 0.0) -> None:
        self.config = config
        self.name = config.name
        self.bus = bus
        self._limits = [dm.MOTOR_LIMITS[m] for m in config.joint_motors]
        if config.gripper_motor is not None:
            self._limits.append(dm.MOTOR_LIMITS[config.gripper_motor])
        self._lower = np.array(config.joint_lower_rad) + config.limit_margin_rad
        self._upper = np.array(config.joint_upper_rad) - config.limit_margin_rad
        self._kp = np.array(config.kp, dtype=float)
        self._kd = np.array(config.kd, dtype=float)
        self._target: Vector = np.zeros(7 if self.has_gripper else 6)
        self._target_velocity: Vector = np.zeros(6)
        self._observation: ArmObservation | None = None
        #: The latest observations, oldest first (`observation_at`).
        self._history: deque[ArmObservation] = deque(maxlen=history_length(config.control_rate_hz))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.scheduling = "SCHED_OTHER"
        self._loop = DeadlineLoop(config.control_rate_hz, phase_s=phase_s)
        self._cycle_ms: deque[float] = deque(maxlen=100_000)

    @property
    def is_leader(self) -> bool:
        return self.config.role is ArmRole.LEADER

    @property
    def is_running(self) -> bool:
        """Its control thread is cycling the bus: commands reach the motors."""
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    @property
    def has_gripper(self) -> bool:
        return self.config.gripper_motor is not None

    # --- lifecycle -------------------------------------------------------------------------

    def start(self, timeout_s: float = 2.0) -> None:
        """Enable the motors in ascending id order, hold where they are, start the thread.
        On any failure every motor is switched off again: none is left enabled unattended."""
        try:
            self._start(timeout_s)
        except BaseException:
            self.stop(disable=True)
            raise

    def _start(self, timeout_s: float) -> None:
        self.bus.drain()
        feedback = [
            self.bus.enable(motor_id, limits)
            for motor_id, limits in zip(self.config.motor_ids, self._limits, strict=True)
        ]
        positions = np.array([f.position_rad for f in feedback])
        self._target = (
            positions[:6]
            if not self.has_gripper
            else np.concatenate([positions[:6], [self._gripper_fraction(positions[6])]])
        )
        self._thread = threading.Thread(target=self._run, name=f"arm-{self.name}", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise DeviceError(f"arm {self.name}: no feedback cycle within {timeout_s} s",
                              device=self.name)  # fmt: skip
        if self.error is not None:
            raise self.error

    def stop(self, disable: bool = True) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if disable:
            self._disable_all()

    def emergency_stop(self) -> None:
        """Hard e-stop: stop commanding and switch every motor off now."""
        self.stop(disable=True)

    def _disable_all(self) -> None:
        for motor_id, limits in zip(self.config.motor_ids, self._limits, strict=True):
            try:
                self.bus.disable(motor_id, limits)
            except DeviceError as exc:
                logger.warning("arm %s: could not disable motor %d: %s", self.name, motor_id, exc)

    # --- control thread --------------------------------------------------------------------

    def _motor_commands(self) -> list[dm.MitCommand]:
        with self._lock:
            target = self._target.copy()
            velocity = self._target_velocity.copy()
        if self.is_leader:
            return [dm.MitCommand(kd=kd) for kd in self.config.leader_kd]
        commands = [
            dm.MitCommand(
                position_rad=float(q), velocity_rad_s=float(v), kp=float(kp), kd=float(kd)
            )
            for q, v, kp, kd in zip(target[:6], velocity, self._kp, self._kd, strict=True)
        ]
        if self.has_gripper:
            commands.append(dm.MitCommand(
                position_rad=self._gripper_rad(float(target[6])),
                kp=self.config.gripper_kp, kd=self.config.gripper_kd,
            ))  # fmt: skip
        return commands

    def _run(self) -> None:
        self.scheduling = try_realtime_priority(self.config.realtime_priority)
        try:
            while self._loop.wait(self._stop):
                started = time.perf_counter()
                commands = list(
                    zip(self.config.motor_ids, self._motor_commands(), self._limits, strict=True)
                )
                if self.config.pipelined:
                    feedback, handle = self.bus.command_all(commands, poll_handle=self.is_leader)
                else:
                    feedback = [self.bus.command(*command) for command in commands]
                    handle = self.bus.poll_handle() if self.is_leader else None
                self._cycle_ms.append((time.perf_counter() - started) * 1000)
                self._publish(feedback, handle)
                self._ready.set()
        except BaseException as exc:  # the thread must never die silently
            self.error = exc
            logger.error("arm %s: control thread stopped: %s", self.name, exc)
            self._ready.set()

    def _publish(self, feedback: list[dm.MotorFeedback], handle: dm.HandleReport | None) -> None:
        joints = feedback[:6]
        gripper = feedback[6] if self.has_gripper else None
        span = self.config.gripper_open_rad - self.config.gripper_closed_rad
        received = [self.bus.received_ns.get(dm.reply_id(m)) for m in self.config.motor_ids[:6]]
        stamps = [t for t in received if t is not None]
        observation = ArmObservation(
            t_ns=round(sum(stamps) / len(stamps)) if stamps else time.monotonic_ns(),
            joint_pos=np.array([f.position_rad for f in joints]),
            joint_vel=np.array([f.velocity_rad_s for f in joints]),
            joint_eff=np.array([f.torque_nm for f in joints]),
            gripper_pos=None if gripper is None else np.array(
                [self._gripper_fraction(gripper.position_rad)]),
            gripper_vel=None if gripper is None else np.array([gripper.velocity_rad_s / span]),
            gripper_eff=None if gripper is None else np.array([gripper.torque_nm]),
            handle=None if handle is None else HandleState(
                handle.trigger, handle.top_button, handle.bottom_button),
            rotor_temp_c=np.array([f.rotor_temp_c for f in feedback]),
        )  # fmt: skip
        with self._lock:
            self._observation = observation
            self._history.append(observation)

    # --- API -------------------------------------------------------------------------------

    def get_observations(self) -> ArmObservation:
        if self.error is not None:
            raise DeviceError(f"arm {self.name} stopped: {self.error}", device=self.name)
        with self._lock:
            observation = self._observation
        if observation is None:
            raise DeviceError(f"arm {self.name} is not started", device=self.name)
        return observation

    def observation_at(self, t_ns: int) -> ArmObservation:
        """The arm's state at monotonic time `t_ns`, interpolated between the two observations
        around it (`interpolate`); never extrapolated: before the oldest kept, the oldest,
        after the latest, the latest (the result's `t_ns` then differs from the one asked).
        The history's times increase: they are on the monotonic clock (`frame_time_ns`),
        which no NTP step moves, so the first entry not before `t_ns` and the one before it
        bracket `t_ns`."""
        latest = self.get_observations()
        with self._lock:
            history = list(self._history)
        if not history or t_ns >= latest.t_ns:
            return latest
        after = next((i for i, o in enumerate(history) if o.t_ns >= t_ns), len(history) - 1)
        return interpolate(history[max(after - 1, 0)], history[after], t_ns)

    def command_joint_pos(self, target: Vector, velocity: Vector | None = None) -> Vector:
        """Command 6 joints (+ the gripper on a follower, 0 closed .. 1 open), clipped to the
        joint limits less the margin; `velocity` (6,) is an optional feed-forward that the
        motors' D term tracks. Returns the position actually commanded."""
        target = np.asarray(target, dtype=float)
        feedforward = np.zeros(6) if velocity is None else np.asarray(velocity, dtype=float)
        clipped = np.clip(target[:6], self._lower, self._upper)
        if self.has_gripper:
            gripper = float(np.clip(target[6], 0.0, 1.0)) if len(target) > 6 else self._target[6]
            clipped = np.concatenate([clipped, [gripper]])
        # No feed-forward into a limit: the clipped joints must come to rest there.
        feedforward = np.where(clipped[:6] == target[:6], feedforward, 0.0)
        with self._lock:
            self._target = clipped
            self._target_velocity = feedforward
        return clipped

    def commanded(self) -> Vector:
        with self._lock:
            return self._target.copy()

    def set_gains(self, kp: Vector, kd: Vector) -> None:
        with self._lock:
            self._kp = np.asarray(kp, dtype=float)
            self._kd = np.asarray(kd, dtype=float)

    def move_to(self, goal: Vector, duration_s: float, rate_hz: float = 100.0,
                stop: threading.Event | None = None) -> None:  # fmt: skip
        """Smooth (minimum-jerk) move from the current command to `goal`; blocks."""
        start = self.commanded()
        goal = np.asarray(goal, dtype=float)
        if self.has_gripper and len(goal) == 6:
            goal = np.concatenate([goal, [start[6]]])
        loop = DeadlineLoop(rate_hz, keep_ticks=int(duration_s * rate_hz) + 2)
        began = time.monotonic()
        while loop.wait(stop):
            if self.error is not None:  # nothing reaches the motors any more
                raise DeviceError(f"arm {self.name} stopped: {self.error}", device=self.name)
            fraction = (time.monotonic() - began) / duration_s
            self.command_joint_pos(minimum_jerk(start, goal, fraction))
            if fraction >= 1.0:
                return

    def home(self, duration_s: float = 2.0, stop: threading.Event | None = None) -> None:
        goal = np.array(self.config.home_rad)
        if self.has_gripper:
            goal = np.concatenate([goal, [1.0]])  # gripper open
        self.move_to(goal, duration_s, stop=stop)

    def loop_stats(self) -> PeriodStats:
        return self._loop.stats()

    def cycle_times_ms(self) -> npt.NDArray[np.float64]:
        """Wall time of each full bus cycle (all motors' round trips plus the handle)."""
        return np.array(self._cycle_ms)

    # --- gripper mapping -------------------------------------------------------------------

    def _gripper_rad(self, fraction: float) -> float:
        closed, opened = self.config.gripper_closed_rad, self.config.gripper_open_rad
        return closed + fraction * (opened - closed)

    def _gripper_fraction(self, radians: float) -> float:
        config = self.config
        return gripper_fraction(radians, config.gripper_closed_rad, config.gripper_open_rad)
