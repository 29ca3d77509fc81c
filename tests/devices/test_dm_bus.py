"""The real driver (dm_bus.py) against the simulator over python-can's virtual bus."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator

import can
import pytest

from raiden_platform.devices import dm_bus
from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.dm_bus import DmMotorBus, frame_time_ns
from raiden_platform.devices.sim.demonstration import ButtonPress, Demonstration
from raiden_platform.devices.sim.motors import SimMotor, SimMotorBus
from raiden_platform.errors import CanBusError, DeviceTimeoutError, MotorFaultError

LIMITS = dm.MOTOR_LIMITS[dm.MotorModel.DM4310]
_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"test-dm-{next(_channels)}"


@pytest.fixture
def sim(channel: str) -> Iterator[SimMotorBus]:
    motors = [SimMotor(i, dm.MotorModel.DM4310) for i in (1, 2)]
    bus = SimMotorBus(channel, motors).start()
    yield bus
    bus.stop()


@pytest.fixture
def driver(channel: str, sim: SimMotorBus) -> Iterator[DmMotorBus]:
    bus = DmMotorBus(channel, interface="virtual", reply_timeout_s=0.02, retries=1)
    yield bus
    bus.close()


def test_enable_command_feedback(driver: DmMotorBus, sim: SimMotorBus) -> None:
    feedback = driver.enable(1, LIMITS)
    assert feedback.status == dm.MotorStatus.ENABLED and sim.motors[1].enabled
    assert not sim.motors[2].enabled
    target = dm.MitCommand(position_rad=0.5, kp=20.0, kd=0.8)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        feedback = driver.command(1, target, LIMITS)
        if abs(feedback.position_rad - 0.5) < 0.01:
            break
        time.sleep(0.005)
    assert feedback.position_rad == pytest.approx(0.5, abs=0.01)
    assert feedback.rotor_temp_c >= 30.0
    assert driver.disable(1, LIMITS).status == dm.MotorStatus.DISABLED


def test_refresh_pings_without_enabling(driver: DmMotorBus, sim: SimMotorBus) -> None:
    assert driver.refresh(2, LIMITS).status == dm.MotorStatus.DISABLED
    assert not sim.motors[2].enabled


def test_set_zero(driver: DmMotorBus, sim: SimMotorBus) -> None:
    sim.motors[1].position_rad = 1.2
    driver.set_zero(1, LIMITS)
    assert abs(driver.refresh(1, LIMITS).position_rad) < 0.01


def test_fault_code_raises_naming_bus_motor_and_fault(
    driver: DmMotorBus, sim: SimMotorBus, channel: str
) -> None:
    driver.enable(1, LIMITS)
    sim.motors[1].faults.status = dm.MotorStatus.OVER_CURRENT
    with pytest.raises(MotorFaultError) as info:
        driver.command(1, dm.MitCommand(), LIMITS)
    assert info.value.motor_id == 1 and info.value.code == 0xA
    assert channel in str(info.value) and "over current" in str(info.value)


def test_enable_clears_a_lost_communication_fault(driver: DmMotorBus, sim: SimMotorBus) -> None:
    sim.motors[1].faults.status = dm.MotorStatus.LOST_COMMUNICATION
    assert driver.enable(1, LIMITS).status == dm.MotorStatus.ENABLED


def test_enable_gives_up_on_a_persistent_fault(driver: DmMotorBus, sim: SimMotorBus) -> None:
    sim.motors[2].faults.status = dm.MotorStatus.ROTOR_OVER_TEMPERATURE
    with pytest.raises(MotorFaultError, match="rotor over temperature"):
        driver.enable(2, LIMITS)


def test_no_reply_times_out(driver: DmMotorBus, sim: SimMotorBus, channel: str) -> None:
    sim.motors[2].faults.no_reply = True
    start = time.monotonic()
    with pytest.raises(DeviceTimeoutError, match=f"motor 2 on bus '{channel}'"):
        driver.enable(2, LIMITS)
    assert time.monotonic() - start < 0.5
    assert driver.timeouts == 2  # first try plus one retry


def test_latency_beyond_the_timeout_is_a_timeout_then_recovers(
    driver: DmMotorBus, sim: SimMotorBus
) -> None:
    sim.motors[1].faults.latency_s = 0.05
    with pytest.raises(DeviceTimeoutError):
        driver.refresh(1, LIMITS)
    sim.motors[1].faults.latency_s = 0.0
    time.sleep(0.12)  # let the late replies arrive; the driver skips them by id and order
    driver.drain()
    assert driver.refresh(1, LIMITS).motor_id == 1


def test_unknown_interface_is_a_bus_error() -> None:
    with pytest.raises(CanBusError, match="cannot open CAN bus"):
        DmMotorBus("can0", interface="no-such-interface")


def test_handle_report(channel: str) -> None:
    demo = Demonstration(seed=3, buttons=(ButtonPress("top", 0.0, 10.0),))
    sim = SimMotorBus(channel, [SimMotor(1, dm.MotorModel.DM4340)], demonstration=demo).start()
    try:
        with DmMotorBus(channel, interface="virtual") as driver:
            report = driver.poll_handle()
            assert report.top_button and not report.bottom_button
            assert 0.0 <= report.trigger <= 1.0
            # The leader's joints follow the person, whatever the motor is told.
            first = driver.refresh(1, dm.MOTOR_LIMITS[dm.MotorModel.DM4340]).position_rad
            time.sleep(0.3)
            second = driver.refresh(1, dm.MOTOR_LIMITS[dm.MotorModel.DM4340]).position_rad
            assert first != second
    finally:
        sim.stop()


def _wall_minus_monotonic_ns() -> int:
    return time.time_ns() - time.monotonic_ns()


def test_a_reply_is_dated_when_it_came_off_the_bus() -> None:
    """The frame's own timestamp (SocketCAN's kernel stamp) when it lies between the request
    going out (less 1 ms) and now, put on the monotonic clock; otherwise the time it was
    read."""
    now_s = time.time()
    sent_ns = round((now_s - 0.005) * 1e9)
    arrived = can.Message(arbitration_id=0x11, data=b"\0" * 8, timestamp=now_s - 0.004)
    t_ns, stamped = frame_time_ns(arrived, sent_ns)
    assert stamped
    assert abs(t_ns + _wall_minus_monotonic_ns() - round((now_s - 0.004) * 1e9)) < 50_000
    # None, an adapter's clock, 1.5 ms before the request, in the future.
    for stamp in (0.0, 12.5, now_s - 0.0065, now_s + 0.5):
        before = time.monotonic_ns()
        message = can.Message(arbitration_id=0x11, data=b"\0" * 8, timestamp=stamp)
        t_ns, stamped = frame_time_ns(message, sent_ns)
        assert not stamped and before <= t_ns <= time.monotonic_ns()


class _SteppedWallClock:
    """dm_bus's `time` module with the wall clock stepped by `step_ns` (an NTP step)."""

    def __init__(self) -> None:
        self.step_ns = 0

    def time_ns(self) -> int:
        return time.time_ns() + self.step_ns

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()


def test_replies_keep_their_order_across_a_step_of_the_wall_clock(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The kernel stamps on the wall clock; a reply read after the clock stepped back half a
    second is still dated after the one read before (the arms' histories stay in order)."""
    clock = _SteppedWallClock()
    monkeypatch.setattr(dm_bus, "time", clock)  # this module only: no other thread sees it
    dated = []
    for step_ns in (0, -500_000_000, 0):
        clock.step_ns = step_ns
        sent_ns = clock.time_ns()
        time.sleep(0.002)
        stamp_s = (clock.time_ns() - 1_000_000) / 1e9  # stamped on arrival, 1 ms ago
        message = can.Message(arbitration_id=0x11, data=b"\0" * 8, timestamp=stamp_s)
        t_ns, stamped = frame_time_ns(message, sent_ns)
        assert stamped
        dated.append(t_ns)
    assert all(0 < b - a < 50_000_000 for a, b in itertools.pairwise(dated)), dated


class _OffsetBus:
    """A python-can bus that answers each frame with a motor reply whose timestamp is on
    another clock: the host's wall clock plus `offset_s` (pcan: boot time + adapter timer)."""

    def __init__(self, offset_s: float) -> None:
        self.offset_s = offset_s
        self.pending: list[can.Message] = []

    def send(self, message: can.Message) -> None:
        feedback = dm.MotorFeedback(message.arbitration_id, dm.MotorStatus.ENABLED,
                                    0.1, 0.0, 0.0, 30, 30)  # fmt: skip
        self.pending.append(can.Message(arbitration_id=dm.reply_id(message.arbitration_id),
                                        data=dm.encode_feedback(feedback, LIMITS),
                                        timestamp=time.time() + self.offset_s))  # fmt: skip

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.pending.pop(0) if self.pending else None

    def shutdown(self) -> None:
        pass


@pytest.mark.parametrize("offset_s", [-0.5, -0.01, 0.2, -1.7e9])
def test_replies_stamped_on_another_clock_are_dated_when_read(channel: str,
                                                              offset_s: float) -> None:  # fmt: skip
    """An adapter whose stamps are offset from the host's clock, even by well under a
    second, is not taken at its word: each reply is dated when read, and counted."""
    with DmMotorBus(channel, interface="virtual") as driver:
        driver._bus = _OffsetBus(offset_s)  # type: ignore[assignment]
        before = time.monotonic_ns()
        driver.command(1, dm.MitCommand(), LIMITS)
        driver.command_all([(m, dm.MitCommand(), LIMITS) for m in (1, 2)])
        after = time.monotonic_ns()
        assert driver.unstamped_replies == 3
        assert all(before <= t <= after for t in driver.received_ns.values())
        driver._bus = _OffsetBus(0.0)  # type: ignore[assignment]  # on the host clock
        driver.command_all([(m, dm.MitCommand(), LIMITS) for m in (1, 2)])
        assert driver.unstamped_replies == 3


def test_each_reply_keeps_when_the_motor_answered(driver: DmMotorBus, sim: SimMotorBus) -> None:
    """The simulator dates a reply with the moment its motor held what it reports; the bus
    keeps that per reply id, also for a pipelined cycle."""
    driver.enable(1, LIMITS)
    driver.enable(2, LIMITS)
    driver.command(1, dm.MitCommand(), LIMITS)
    # A frame's timestamp is float seconds: host nanoseconds to within 0.24 us; it is kept
    # on the monotonic clock (the wall - monotonic offset, read twice, adds a few us).
    offset = _wall_minus_monotonic_ns()
    assert abs(driver.received_ns[dm.reply_id(1)] + offset - sim.answered_host_ns) < 20_000
    before = time.monotonic_ns()
    driver.command_all([(m, dm.MitCommand(), LIMITS) for m in (1, 2)])
    received = [driver.received_ns[dm.reply_id(m)] for m in (1, 2)]
    assert before - 20_000 <= received[0] <= received[1] + 20_000
    assert abs(received[1] + offset - sim.answered_host_ns) < 20_000
    assert received[1] <= time.monotonic_ns() and driver.unstamped_replies == 0
