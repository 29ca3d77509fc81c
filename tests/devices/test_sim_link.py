"""The `sim_link` python-can interface, and the motor simulator answering over it from a
process of its own."""

from __future__ import annotations

import itertools
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.config import ArmRole
from raiden_platform.devices.dm_bus import DmMotorBus
from raiden_platform.devices.sim.motor_process import MotorSimulatorProcess
from raiden_platform.devices.yam_arm import YamArm
from raiden_platform.errors import DeviceError, DeviceTimeoutError
from tests.fixtures.sim_rig import arm_config

_channels = itertools.count()
_run = uuid.uuid4().hex[:6]
LIMITS = dm.MOTOR_LIMITS[dm.MotorModel.DM4340]


def _channel() -> str:
    return f"link-{_run}-{next(_channels)}"


@pytest.fixture
def link_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = _channel()
    host = can.Bus(interface="sim_link", channel=channel)
    device = can.Bus(interface="sim_link", channel=channel, side="device")
    yield host, device
    host.shutdown()
    device.shutdown()


def test_frames_cross_the_link_both_ways(link_pair: tuple[can.BusABC, can.BusABC]) -> None:
    host, device = link_pair
    host.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02\x03", is_extended_id=False))
    host.send(can.Message(arbitration_id=0x1ABCDE, data=bytes(range(8)), is_extended_id=True))
    first, second = device.recv(1.0), device.recv(1.0)
    assert first is not None and second is not None
    assert (first.arbitration_id, bytes(first.data), first.is_extended_id) == (
        0x7FF, b"\x01\x02\x03", False)  # fmt: skip
    assert (second.arbitration_id, bytes(second.data), second.is_extended_id) == (
        0x1ABCDE, bytes(range(8)), True)  # fmt: skip
    device.send(can.Message(arbitration_id=0x11, data=b"\xff" * 8, is_extended_id=False))
    reply = host.recv(1.0)
    assert reply is not None and reply.arbitration_id == 0x11
    assert host.recv(0) is None and host.recv(0.01) is None  # nothing else: no echo of our own


def test_a_frame_with_nobody_listening_is_lost_not_an_error() -> None:
    host = can.Bus(interface="sim_link", channel=_channel())
    try:
        host.send(can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False))
        assert host.recv(0.01) is None
    finally:
        host.shutdown()


def test_one_side_of_a_channel_opens_once() -> None:
    channel = _channel()
    host = can.Bus(interface="sim_link", channel=channel)
    try:
        with pytest.raises(can.CanInitializationError, match="already open"):
            can.Bus(interface="sim_link", channel=channel)
    finally:
        host.shutdown()


def test_a_full_receiver_drops_frames_instead_of_blocking(
    link_pair: tuple[can.BusABC, can.BusABC],
) -> None:
    host, device = link_pair
    began = time.monotonic()
    for _ in range(50):  # nobody reads: the kernel queues ten
        host.send(can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False))
    assert time.monotonic() - began < 0.5
    assert host.frames_dropped > 0  # type: ignore[attr-defined]
    received = 0
    while device.recv(0) is not None:
        received += 1
    assert received + host.frames_dropped == 50  # type: ignore[attr-defined]


def test_driver_commands_motors_simulated_in_another_process() -> None:
    follower = arm_config(ArmRole.FOLLOWER, interface="sim_link", channel=_channel())
    simulator = MotorSimulatorProcess([follower], seed=1).start()
    try:
        with DmMotorBus(follower.channel, interface="sim_link", reply_timeout_s=0.05) as bus:
            feedback = bus.enable(1, LIMITS)
            assert feedback.status == dm.MotorStatus.ENABLED
            start = feedback.position_rad
            target = start + 0.3
            command = dm.MitCommand(position_rad=target, kp=40.0, kd=1.0)
            for _ in range(60):  # 0.6 s of 100 Hz commands: the motor gets there
                feedback = bus.command(1, command, LIMITS)
                time.sleep(0.01)
            assert abs(feedback.position_rad - target) < 0.05
        assert simulator.cpu_s() > 0
    finally:
        simulator.stop()


def test_handle_buttons_pressed_in_the_simulator_process_reach_the_arm() -> None:
    leader = arm_config(ArmRole.LEADER, interface="sim_link", channel=_channel())
    simulator = MotorSimulatorProcess([leader], seed=2).start()
    try:
        with DmMotorBus(leader.channel, interface="sim_link", reply_timeout_s=0.05) as bus:
            arm = YamArm(leader, bus)
            arm.start()
            try:
                simulator.press("top", duration_s=0.5)
                deadline = time.monotonic() + 2
                while time.monotonic() < deadline:
                    handle = arm.get_observations().handle
                    if handle is not None and handle.top_button:
                        break
                    time.sleep(0.01)
                else:
                    pytest.fail("the press never reached the arm")
                assert np.all(np.isfinite(arm.get_observations().joint_pos))
            finally:
                arm.stop()
    finally:
        simulator.stop()


def test_a_motor_with_no_simulator_times_out_naming_bus_and_motor() -> None:
    channel = _channel()
    with (
        DmMotorBus(channel, interface="sim_link", reply_timeout_s=0.01, retries=1) as bus,
        pytest.raises(DeviceTimeoutError, match=f"motor 1 on bus '{channel}'"),
    ):
        bus.enable(1, LIMITS)


def test_a_simulator_that_cannot_start_says_why() -> None:
    follower = arm_config(ArmRole.FOLLOWER, interface="sim_link", channel=_channel())
    first = MotorSimulatorProcess([follower]).start()
    try:
        with pytest.raises(DeviceError, match=r"failed to start: .*already open"):
            MotorSimulatorProcess([follower]).start()
    finally:
        first.stop()
