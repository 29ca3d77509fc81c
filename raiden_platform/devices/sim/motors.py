"""Simulated DM motors answering on a CAN bus (python-can's `virtual` bus, or `sim_link` from a
process of their own) with exactly the frames real motors send. One responder thread per bus;
the driver in dm_bus.py cannot tell the difference.

Physics per motor: the MIT law (tau = kp*(p_des-p) + kd*(v_des-v) + tau_ff) drives an inertia
with viscous and Coulomb friction, hard joint limits, and first-order coil and FET temperatures.
A leader's joints are moved by a simulated person (sim.demonstration.Demonstration) instead.
Faults can be injected per motor: no reply, a status code, extra latency.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.sim.demonstration import Demonstration
from raiden_platform.devices.sim.follower_states import FollowerStateWriter
from raiden_platform.pacing import try_realtime_priority

logger = logging.getLogger(__name__)

MAX_SUBSTEP_S = 0.001
SIMULATOR_PRIORITY = 35
AMBIENT_C = 30.0


@dataclass
class MotorFaults:
    """Knobs a test (or the rig config) turns to make a motor misbehave."""

    no_reply: bool = False
    status: int | None = None  # report this status code instead of the real one
    latency_s: float = 0.0


@dataclass
class SimMotor:
    motor_id: int
    model: dm.MotorModel
    lower_rad: float = -3.0
    upper_rad: float = 3.0
    inertia: float = 0.01  # kg m^2 at the output
    viscous: float = 0.05  # N m s / rad
    coulomb: float = 0.05  # N m
    position_rad: float = 0.0
    velocity_rad_s: float = 0.0
    torque_nm: float = 0.0
    enabled: bool = False
    rotor_temp_c: float = AMBIENT_C
    mos_temp_c: float = AMBIENT_C
    command: dm.MitCommand = field(default_factory=dm.MitCommand)
    faults: MotorFaults = field(default_factory=MotorFaults)
    zero_offset_rad: float = 0.0
    limits: dm.MotorLimits = field(init=False)
    _last_s: float | None = None

    def __post_init__(self) -> None:
        self.limits = dm.MOTOR_LIMITS[self.model]

    def _elapsed_s(self, now_s: float) -> float:
        """Seconds since the last update, now `now_s`; at most 0.1, so a stalled simulator
        cannot explode."""
        last = now_s if self._last_s is None else self._last_s
        self._last_s = now_s
        return min(now_s - last, 0.1)

    def advance(self, now_s: float) -> None:
        """Integrate from the last update to `now_s` under the command held meanwhile."""
        remaining = self._elapsed_s(now_s)
        while remaining > 1e-9:
            dt = min(remaining, MAX_SUBSTEP_S)
            remaining -= dt
            self._step(dt)

    def _step(self, dt: float) -> None:
        # Locals and math, not attributes and numpy: this runs ~10^4 times a second.
        position, velocity = self.position_rad, self.velocity_rad_s
        tau = self._motor_torque(position, velocity)
        friction = self.viscous * velocity + self.coulomb * math.tanh(velocity / 0.01)
        velocity += (tau - friction) / self.inertia * dt
        position += velocity * dt
        if not self.lower_rad <= position <= self.upper_rad:
            position = min(max(position, self.lower_rad), self.upper_rad)
            velocity = 0.0
        self.position_rad, self.velocity_rad_s = position, velocity
        self.torque_nm = tau
        self._heat(tau, dt)

    def move_by_hand(self, position_rad: float, velocity_rad_s: float, now_s: float) -> None:
        """A person moves the joint (a leader): no dynamics to integrate, but the motor still
        pushes back with its MIT law, and that torque heats it."""
        self.position_rad, self.velocity_rad_s = position_rad, velocity_rad_s
        self.torque_nm = self._motor_torque(position_rad, velocity_rad_s)
        self._heat(self.torque_nm, self._elapsed_s(now_s))

    def _motor_torque(self, position: float, velocity: float) -> float:
        if not self.enabled:
            return 0.0
        c = self.command
        tau = c.kp * (c.position_rad - position) + c.kd * (c.velocity_rad_s - velocity)
        t_max = self.limits.t_max
        return min(max(tau + c.torque_nm, -t_max), t_max)

    def _heat(self, tau: float, dt: float) -> None:
        # Copper losses heat the coil (time constant ~60 s); the FET follows more slowly.
        relative = tau / self.limits.t_max
        self.rotor_temp_c += (40.0 * relative**2 - (self.rotor_temp_c - AMBIENT_C) / 60.0) * dt
        self.mos_temp_c += ((self.rotor_temp_c - self.mos_temp_c) / 120.0) * dt

    def status(self) -> int:
        if self.faults.status is not None:
            return self.faults.status
        return dm.MotorStatus.ENABLED if self.enabled else dm.MotorStatus.DISABLED

    def feedback(self) -> dm.MotorFeedback:
        return dm.MotorFeedback(
            motor_id=self.motor_id & 0xF,
            status=self.status(),
            position_rad=self.position_rad - self.zero_offset_rad,
            velocity_rad_s=self.velocity_rad_s,
            torque_nm=self.torque_nm,
            mos_temp_c=self.mos_temp_c,
            rotor_temp_c=self.rotor_temp_c,
        )


class SimMotorBus:
    """Answers on one virtual CAN channel for a set of motors and, on a leader, a handle."""

    def __init__(
        self,
        channel: str,
        motors: list[SimMotor],
        *,
        demonstration: Demonstration | None = None,
        handle_device: int = 1,
        interface: str = "virtual",
        bus_options: dict[str, Any] | None = None,
        states: FollowerStateWriter | None = None,
    ) -> None:
        """`interface`: "virtual" to answer drivers in this process, "sim_link" (with
        `bus_options` side="device", host_pid=...) to answer them from a process of its own.
        `states`: where a follower's motors publish their positions for the sim cameras."""
        self.channel = channel
        self.motors = {motor.motor_id: motor for motor in motors}
        self.demonstration = demonstration
        self.handle_device = handle_device
        self.handle_faults = MotorFaults()
        self.frames_answered = 0
        self.states = states
        self._pose_cache: tuple[float, np.ndarray, np.ndarray] | None = None
        self.cpu_s = 0.0
        self._stop = threading.Event()
        self._started_s = time.monotonic()
        #: Host time minus monotonic time, read once: an answer's host time comes from the
        #: same clock reading as the time its motor is moved to, as the sim cameras' does.
        self._host_minus_monotonic_ns = time.time_ns() - time.monotonic_ns()
        #: The host time (ns) of the latest answer: when its motor held what it reported.
        self.answered_host_ns = 0
        options = dict(bus_options or {})
        if interface == "virtual":  # replies keep the time the motor answered (see _run)
            options.setdefault("preserve_timestamps", True)
        self._bus = can.Bus(interface=interface, channel=channel, **options)
        self._thread = threading.Thread(target=self._run, name=f"sim-bus-{channel}", daemon=True)

    def start(self) -> SimMotorBus:
        self._started_s = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._bus.shutdown()

    def elapsed_s(self) -> float:
        return time.monotonic() - self._started_s

    def _run(self) -> None:
        # Real motors answer from their own microcontrollers; the simulator stands in for
        # that hardware, so it must not wait behind the cameras for a core. Below the arm
        # threads (40), though: from its own process it would otherwise preempt a driver
        # that holds a lock the teleop loop needs.
        try_realtime_priority(SIMULATOR_PRIORITY)
        while not self._stop.is_set():
            message = self._bus.recv(timeout=0.05)
            if message is None:
                continue
            cpu_start = time.thread_time()
            try:
                reply = self._answer(message.arbitration_id, bytes(message.data))
            except Exception:  # a simulator bug must be visible, not a silent dead bus
                logger.exception("simulator on %s failed on frame 0x%X", self.channel,
                                 message.arbitration_id)  # fmt: skip
                raise
            self.cpu_s += time.thread_time() - cpu_start
            if reply is not None:
                reply_id, payload, latency_s = reply
                if latency_s > 0:
                    time.sleep(latency_s)
                # Stamped when the motor answered (plus any latency injected): the time a
                # real bus's kernel would stamp it on arrival, less its ~0.1 ms on the wire.
                sent_ns = self.answered_host_ns + round(latency_s * 1e9)
                self._bus.send(can.Message(arbitration_id=reply_id, data=payload,
                                           is_extended_id=False,
                                           timestamp=sent_ns / 1e9))  # fmt: skip
                self.frames_answered += 1

    def publish_states(self) -> None:
        """Every motor's position now, to `states` (before the drivers' first frame)."""
        if self.states is not None:
            host_ns = time.time_ns()
            for motor in self.motors.values():
                self.states.record(motor.motor_id, host_ns,
                                   motor.position_rad - motor.zero_offset_rad)  # fmt: skip

    def _answer(self, arbitration_id: int, data: bytes) -> tuple[int, bytes, float] | None:
        monotonic_ns = time.monotonic_ns()
        now_s = monotonic_ns / 1e9 - self._started_s
        host_ns = self.answered_host_ns = monotonic_ns + self._host_minus_monotonic_ns
        if arbitration_id == dm.HANDLE_REQUEST_ID and self.demonstration is not None:
            return self._answer_handle(now_s)
        if arbitration_id == dm.REGISTER_ID:
            refreshed = dm.parse_refresh(data)
            motor = self.motors.get(refreshed) if refreshed is not None else None
            return self._reply(motor, now_s) if motor else None
        motor = self.motors.get(arbitration_id)
        if motor is None:
            return None
        special = dm.parse_special(data)
        if special is dm.SpecialCommand.CLEAR_ERROR:
            if motor.faults.status == dm.MotorStatus.LOST_COMMUNICATION:
                motor.faults.status = None
            return None  # real motors do not answer clear-error
        if not self._moved_by_hand(motor):
            motor.advance(now_s)
            if self.states is not None:  # where the arm is, for the sim cameras
                self.states.record(motor.motor_id, host_ns,
                                   motor.position_rad - motor.zero_offset_rad)  # fmt: skip
        if special is dm.SpecialCommand.ENABLE:
            motor.enabled = True
            motor.command = dm.MitCommand(position_rad=motor.position_rad)
        elif special is dm.SpecialCommand.DISABLE:
            motor.enabled = False
        elif special is dm.SpecialCommand.SET_ZERO:
            motor.zero_offset_rad = motor.position_rad
        else:
            motor.command = dm.decode_mit(data, motor.limits)
        return self._reply(motor, now_s)

    def _reply(self, motor: SimMotor, now_s: float) -> tuple[int, bytes, float] | None:
        if motor.faults.no_reply:
            return None
        if self._moved_by_hand(motor):
            assert self.demonstration is not None
            # A person holds the leader: its joints go where the demonstration goes. One
            # evaluation serves a whole cycle's frames (they arrive within a millisecond).
            if self._pose_cache is None or abs(self._pose_cache[0] - now_s) > 0.0005:
                self._pose_cache = (now_s, *self.demonstration.joints(now_s))
            _, positions, velocities = self._pose_cache
            joint = motor.motor_id - 1
            motor.move_by_hand(float(positions[joint]), float(velocities[joint]), now_s)
        payload = dm.encode_feedback(motor.feedback(), motor.limits)
        return dm.reply_id(motor.motor_id), payload, motor.faults.latency_s

    def _moved_by_hand(self, motor: SimMotor) -> bool:
        return self.demonstration is not None and motor.motor_id <= 6

    def _answer_handle(self, now_s: float) -> tuple[int, bytes, float] | None:
        assert self.demonstration is not None
        if self.handle_faults.no_reply:
            return None
        top, bottom = self.demonstration.buttons(now_s)
        report = dm.HandleReport(
            device=self.handle_device,
            position_counts=dm.trigger_to_counts(self.demonstration.trigger(now_s)),
            velocity_counts=0,
            inputs=int(top) | (int(bottom) << 1),
        )
        return dm.HANDLE_REPORT_ID, dm.encode_handle_report(report), self.handle_faults.latency_s
