"""The motor side of a simulated rig: one SimMotorBus per arm, with simulated people moving the
leaders. Cameras are simulated separately (sim/camera.py).

`RigSimulator` answers the arms whose bus is `virtual`, in this process (tests reach into its
motors to inject faults). For `sim_link` arms, sim/motor_process.py runs the same simulator
in a process of its own."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from raiden_platform.devices.config import ArmConfig, ArmRole, Side
from raiden_platform.devices.sim.demonstration import ButtonPress, Demonstration
from raiden_platform.devices.sim.follower_states import FollowerStates, FollowerStateWriter
from raiden_platform.devices.sim.motors import SimMotor, SimMotorBus

logger = logging.getLogger(__name__)

#: Where a simulated person works: elbow and shoulder bent, in front of the robot.
WORKING_POSE_OFFSET_RAD = np.array([0.0, 0.8, 0.8, 0.0, 0.0, 0.0])


class MotorSimulator(Protocol):
    """What the rest of the rig sees of a simulator, in this process or in its own."""

    in_this_process: bool

    def press(self, button: str, duration_s: float = 0.15) -> None: ...

    def cpu_s(self) -> float:
        """CPU seconds it has used: its responder threads' time spent answering (in this
        process), or its whole process's."""
        ...

    def stop(self) -> None: ...


class RigSimulator:
    in_this_process = True

    def __init__(
        self,
        arms: Sequence[ArmConfig],
        *,
        seed: int = 0,
        latency_s: float = 0.0,
        buttons: tuple[ButtonPress, ...] = (),
        interface: str = "virtual",
        bus_options: dict[str, Any] | None = None,
        states: str | None = None,
    ) -> None:
        """`states`: the name of a `FollowerStates` block the followers' motors publish
        their positions to (for the sim cameras)."""
        self.arms = [a for a in arms if a.interface == interface]
        self.interface = interface
        self.bus_options = bus_options
        self.seed = seed
        self.latency_s = latency_s
        self.buttons = buttons
        self.buses: dict[str, SimMotorBus] = {}
        self.demonstrations: dict[Side, Demonstration] = {}
        self._states_name = states
        self.states: FollowerStates | None = None

    def _motors(self, arm: ArmConfig) -> list[SimMotor]:
        motors = []
        for motor_id, model, low, high, home in zip(
            range(1, 7), arm.joint_motors, arm.joint_lower_rad, arm.joint_upper_rad,
            arm.home_rad, strict=True,
        ):  # fmt: skip
            motor = SimMotor(motor_id, model, lower_rad=low, upper_rad=high, position_rad=home)
            # Proximal joints carry more of the arm.
            motor.inertia = 0.02 if motor_id <= 3 else 0.005
            motors.append(motor)
        if arm.gripper_motor is not None:
            low = min(arm.gripper_closed_rad, arm.gripper_open_rad) - 0.05
            high = max(arm.gripper_closed_rad, arm.gripper_open_rad) + 0.05
            motors.append(SimMotor(7, arm.gripper_motor, lower_rad=low, upper_rad=high,
                                   position_rad=arm.gripper_open_rad, inertia=0.002))  # fmt: skip
        for motor in motors:
            motor.faults.latency_s = self.latency_s
        return motors

    def start(self) -> RigSimulator:
        if self._states_name is not None:
            self.states = FollowerStates.attach(self._states_name)
        for index, arm in enumerate(self.arms):
            demonstration = None
            writer = None
            if arm.role is ArmRole.FOLLOWER and self.states is not None:
                gripper = (arm.gripper_closed_rad, arm.gripper_open_rad)
                writer = FollowerStateWriter(self.states, arm.side.value, gripper)
            if arm.role is ArmRole.LEADER:
                side_seed = self.seed * 100 + (0 if arm.side is Side.LEFT else 1)
                demonstration = Demonstration(
                    side_seed,
                    home_rad=np.array(arm.home_rad) + WORKING_POSE_OFFSET_RAD,
                    buttons=self.buttons,
                )
                self.demonstrations[arm.side] = demonstration
            bus = SimMotorBus(arm.channel, self._motors(arm), demonstration=demonstration,
                              handle_device=index + 1, interface=self.interface,
                              bus_options=self.bus_options, states=writer)  # fmt: skip
            bus.publish_states()
            self.buses[arm.name] = bus.start()
        logger.debug("simulator answering on %s", ", ".join(a.channel for a in self.arms))
        return self

    def stop(self) -> None:
        for bus in self.buses.values():
            bus.stop()
        self.buses.clear()
        if self.states is not None:
            self.states.close()
            self.states = None

    def cpu_s(self) -> float:
        """CPU time the simulator's responder threads spent answering frames."""
        return sum(bus.cpu_s for bus in self.buses.values())

    def press(self, button: str, duration_s: float = 0.15) -> None:
        """Press a handle button on every simulated leader now (keyboard input, tests)."""
        for bus in self.buses.values():
            if bus.demonstration is not None:
                bus.demonstration.press(button, bus.elapsed_s(), duration_s)
