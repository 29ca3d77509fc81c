"""DmMotorBus: one CAN bus of DM motors (and optionally a teaching handle), strict
request/response as real motors expect: one frame out, one reply back, before the next.

The same code drives a real SocketCAN bus and the simulator on python-can's `virtual`
interface; only the interface and channel differ.
"""

from __future__ import annotations

import logging
import time

import can

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.errors import CanBusError, DeviceTimeoutError, MotorFaultError

logger = logging.getLogger(__name__)

#: i2rt waits up to 10 ms per try (§11 of the protocol sheet).
DEFAULT_REPLY_TIMEOUT_S = 0.010
DEFAULT_RETRIES = 3
ENABLE_ATTEMPTS = 3
#: A reply's own stamp may lie this much before the host time taken ahead of its request:
#: the two readings of the wall clock are not atomic with the send. Further back, or after
#: the read, the stamp is on another clock (python-can's pcan: boot time plus the adapter's
#: hardware timer), or the wall clock was stepped: the time it was read is used instead.
STAMP_SLACK_NS = 1_000_000


def frame_time_ns(message: can.Message, sent_ns: int) -> tuple[int, bool]:
    """When `message` was read off the bus, on the host's monotonic clock (ns), and whether
    the frame's own stamp gave it. SocketCAN stamps each frame in the kernel as it arrives
    (`SO_TIMESTAMPNS`, the host's wall clock); python-can's `virtual` bus stamps it when sent,
    `sim_link` when read. The stamp is used only if it lies between the wall time taken
    before the request went out (`sent_ns`, less `STAMP_SLACK_NS`) and now; otherwise: now.

    The result is on the monotonic clock so an NTP step of the wall clock during a recording
    cannot put an arm's observation history out of order (`YamArm.observation_at` searches
    it): the wall stamp is converted once, here, by the wall - monotonic offset of this
    instant. The recorder puts it on its reference clock by its age."""
    wall_ns = time.time_ns()
    monotonic_ns = time.monotonic_ns()
    stamp_ns = round(message.timestamp * 1e9) if message.timestamp > 0 else 0
    if sent_ns - STAMP_SLACK_NS <= stamp_ns <= wall_ns:
        return stamp_ns - (wall_ns - monotonic_ns), True
    return monotonic_ns, False


class DmMotorBus:
    """A CAN bus carrying DM motors. Not thread-safe: one control thread owns it."""

    def __init__(
        self,
        channel: str,
        *,
        interface: str = "socketcan",
        bitrate: int = 1_000_000,
        reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        self.channel = channel
        self.interface = interface
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self.round_trips = 0
        self.timeouts = 0
        self.stale_replies = 0
        #: Replies whose own stamp was unusable (`frame_time_ns`): dated when they were read.
        self.unstamped_replies = 0
        #: reply id -> monotonic time (ns) its latest frame was read off the bus
        #: (`frame_time_ns`).
        self.received_ns: dict[int, int] = {}
        #: Wall time (ns) taken before the latest request went out (`frame_time_ns`).
        self._sent_ns = 0
        try:
            self._bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, OSError, ValueError) as exc:
            raise CanBusError(
                f"cannot open CAN bus {channel!r} ({interface}): {exc}", device=channel
            ) from exc

    def close(self) -> None:
        self._bus.shutdown()

    def __enter__(self) -> DmMotorBus:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- transport -------------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> None:
        message = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self._bus.send(message)
        except can.CanError as exc:
            raise CanBusError(f"bus {self.channel!r}: send failed: {exc}", self.channel) from exc

    def _receive(self, expected_id: int, deadline: float) -> bytes | None:
        """The payload of the next frame with `expected_id` before `deadline`; frames with other
        ids (late replies to an earlier try) are dropped."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                message = self._bus.recv(timeout=remaining)
            except can.CanError as exc:
                raise CanBusError(
                    f"bus {self.channel!r}: receive failed: {exc}", self.channel
                ) from exc
            if message is None:
                return None
            if message.arbitration_id == expected_id:
                self._date(expected_id, message)
                return bytes(message.data)

    def _date(self, reply_id: int, message: can.Message) -> None:
        self.received_ns[reply_id], stamped = frame_time_ns(message, self._sent_ns)
        if not stamped:
            self.unstamped_replies += 1

    def _drop_stale(self) -> None:
        """Throw away replies that arrived after their deadline, so they cannot pass for the
        answer to this request (each would otherwise put the feedback one cycle behind)."""
        try:
            while self._bus.recv(timeout=0) is not None:
                self.stale_replies += 1
        except can.CanError as exc:
            raise CanBusError(f"bus {self.channel!r}: receive failed: {exc}", self.channel) from exc

    def request(self, arbitration_id: int, data: bytes, reply_to: int, what: str) -> bytes:
        """Send `data` and return the reply from `reply_to`, resending on a timeout."""
        self._drop_stale()
        for attempt in range(1 + self.retries):
            self._sent_ns = time.time_ns()
            self._send(arbitration_id, data)
            reply = self._receive(reply_to, time.monotonic() + self.reply_timeout_s)
            if reply is not None:
                self.round_trips += 1
                return reply
            self.timeouts += 1
            logger.debug("bus %s: no reply from %s (try %d)", self.channel, what, attempt + 1)
        raise DeviceTimeoutError(
            f"{what} on bus {self.channel!r} did not answer within "
            f"{self.reply_timeout_s * 1000:.0f} ms ({1 + self.retries} tries)",
            device=f"{self.channel}/{what}",
        )

    def drain(self, duration_s: float = 0.05) -> int:
        """Throw away whatever is queued (stale replies) for up to `duration_s`."""
        drained = 0
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if self._bus.recv(timeout=0.001) is None:
                break
            drained += 1
        return drained

    # --- motors ----------------------------------------------------------------------------

    def _raise_on_fault(self, motor_id: int, feedback: dm.MotorFeedback) -> None:
        if feedback.status != dm.MotorStatus.ENABLED:
            raise MotorFaultError(
                self.channel, motor_id, feedback.status, dm.describe_status(feedback.status)
            )

    def enable(self, motor_id: int, limits: dm.MotorLimits) -> dm.MotorFeedback:
        """Turn a motor on; clear a pending fault and retry as i2rt does (§9)."""
        feedback = self.special(motor_id, dm.SpecialCommand.ENABLE, limits)
        for _ in range(ENABLE_ATTEMPTS - 1):
            if feedback.status == dm.MotorStatus.ENABLED:
                break
            logger.warning(
                "bus %s motor %d: %s at enable; clearing", self.channel, motor_id,
                dm.describe_status(feedback.status),
            )  # fmt: skip
            self.clear_error(motor_id)
            feedback = self.special(motor_id, dm.SpecialCommand.ENABLE, limits)
        self._raise_on_fault(motor_id, feedback)
        return feedback

    def disable(self, motor_id: int, limits: dm.MotorLimits) -> dm.MotorFeedback:
        return self.special(motor_id, dm.SpecialCommand.DISABLE, limits)

    def set_zero(self, motor_id: int, limits: dm.MotorLimits) -> dm.MotorFeedback:
        return self.special(motor_id, dm.SpecialCommand.SET_ZERO, limits)

    def clear_error(self, motor_id: int) -> None:
        """Clear-error frames get no reply; i2rt sends three (§3)."""
        for _ in range(3):
            self._send(motor_id, dm.special_frame(dm.SpecialCommand.CLEAR_ERROR))
        self.drain(0.003)

    def special(
        self, motor_id: int, command: dm.SpecialCommand, limits: dm.MotorLimits
    ) -> dm.MotorFeedback:
        reply = self.request(
            motor_id, dm.special_frame(command), dm.reply_id(motor_id), f"motor {motor_id}"
        )
        return dm.decode_feedback(reply, limits)

    def refresh(self, motor_id: int, limits: dm.MotorLimits) -> dm.MotorFeedback:
        """One feedback frame without commanding the motor: a safe ping (§7)."""
        reply = self.request(
            dm.REGISTER_ID, dm.refresh_frame(motor_id), dm.reply_id(motor_id), f"motor {motor_id}"
        )
        return dm.decode_feedback(reply, limits)

    def command(
        self, motor_id: int, command: dm.MitCommand, limits: dm.MotorLimits
    ) -> dm.MotorFeedback:
        """One MIT command; the motor's feedback, or MotorFaultError if it reports a fault."""
        reply = self.request(
            motor_id, dm.encode_mit(command, limits), dm.reply_id(motor_id), f"motor {motor_id}"
        )
        feedback = dm.decode_feedback(reply, limits)
        self._raise_on_fault(motor_id, feedback)
        return feedback

    def command_all(
        self,
        commands: list[tuple[int, dm.MitCommand, dm.MotorLimits]],
        *,
        poll_handle: bool = False,
    ) -> tuple[list[dm.MotorFeedback], dm.HandleReport | None]:
        """One control cycle, pipelined: send every motor's command (and the handle poll)
        back to back, then collect the replies by id. Replies carry distinct ids, so nothing
        is ambiguous; a missing reply falls back to a strict request with retries.

        Pipelining is a choice made here, not i2rt's (it waits for each reply before the next
        command). It cuts a 7-motor cycle from 7 round trips to about one, which is what lets
        four simulated arms share two cores with the cameras. Set `pipelined = false` in an
        arm's config to use strict request/response (not verified on real motors here)."""
        self._drop_stale()
        expected: dict[int, tuple[int, dm.MitCommand, dm.MotorLimits]] = {}
        self._sent_ns = time.time_ns()  # before the first send: replies come after it
        for motor_id, command, limits in commands:
            self._send(motor_id, dm.encode_mit(command, limits))
            expected[dm.reply_id(motor_id)] = (motor_id, command, limits)
        if poll_handle:
            self._send(dm.HANDLE_REQUEST_ID, dm.handle_poll_frame())
        replies = self._collect(set(expected) | ({dm.HANDLE_REPORT_ID} if poll_handle else set()))
        self.round_trips += len(replies)
        feedback = []
        for reply_to, (motor_id, command, limits) in expected.items():
            data = replies.get(reply_to)
            if data is None:  # fall back to a strict request, with retries
                self.timeouts += 1
                data = self.request(motor_id, dm.encode_mit(command, limits), reply_to,
                                    f"motor {motor_id}")  # fmt: skip
            result = dm.decode_feedback(data, limits)
            self._raise_on_fault(motor_id, result)
            feedback.append(result)
        handle = None
        if poll_handle:
            data = replies.get(dm.HANDLE_REPORT_ID)
            handle = dm.decode_handle_report(data) if data is not None else self.poll_handle()
        return feedback, handle

    def _collect(self, wanted: set[int]) -> dict[int, bytes]:
        replies: dict[int, bytes] = {}
        deadline = time.monotonic() + self.reply_timeout_s
        while len(replies) < len(wanted):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                message = self._bus.recv(timeout=remaining)
            except can.CanError as exc:
                raise CanBusError(f"bus {self.channel!r}: receive failed: {exc}",
                                  self.channel) from exc  # fmt: skip
            if message is None:
                break
            if message.arbitration_id in wanted:
                replies[message.arbitration_id] = bytes(message.data)
                self._date(message.arbitration_id, message)
        return replies

    # --- teaching handle -------------------------------------------------------------------

    def poll_handle(self) -> dm.HandleReport:
        reply = self.request(
            dm.HANDLE_REQUEST_ID, dm.handle_poll_frame(), dm.HANDLE_REPORT_ID, "teaching handle"
        )
        return dm.decode_handle_report(reply)
