"""`sim_link`: a python-can interface that carries CAN frames between two processes of one
host, so the motor simulator can run in a process of its own, as real motors run on their
own microcontrollers.

python-can's `virtual` bus only reaches buses in the same process, and its UDP multicast bus
echoes every frame back to its sender and lets buses on one port hear each other. This link
is point to point instead: per channel, two Unix datagram sockets in the abstract namespace
(nothing on disk to clean up), one for the drivers' side ("host") and one for the
simulator's ("device"), named after the host process so two rigs never meet. A frame is 22
bytes: id, flags, length, data, and when it went on the link (host ns: the message's own
`timestamp` when the sender set one, else the time it was sent). The receiver's message
carries that time, as SocketCAN stamps a frame in the kernel when it comes off the wire, not
when the driver gets round to reading it. As on a real bus, a frame nobody can take is lost
(no node listening yet, or the receiver's queue full), and the driver's reply timeout says
so.

Registered as a python-can interface in pyproject.toml, so a driver opens it as any other:
`can.Bus(interface="sim_link", channel="can_leader_l")`.
"""

from __future__ import annotations

import os
import socket
import struct
import time
from typing import Any

import can

FRAME = struct.Struct("<IBB8sq")
EXTENDED_ID = 0x1
SIDES = ("host", "device")


def address(host_pid: int, channel: str, side: str) -> bytes:
    """The abstract socket name of one side of one channel."""
    return f"\0raiden-sim-link/{host_pid}/{channel}/{side}".encode()


class SimLinkBus(can.BusABC):
    def __init__(
        self,
        channel: Any = "can0",
        *,
        side: str = "host",
        host_pid: int | None = None,
        **kwargs: Any,
    ) -> None:
        """`side`: "host" for the drivers (the default, so a rig config needs nothing more),
        "device" for the simulator. `host_pid`: the drivers' process; a simulator started by
        that process passes it, the host side defaults to its own."""
        if side not in SIDES:
            raise ValueError(f"sim_link side must be one of {SIDES}, not {side!r}")
        pid = os.getpid() if host_pid is None else host_pid
        peer_side = SIDES[1 - SIDES.index(side)]
        self._peer = address(pid, str(channel), peer_side)
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._socket.bind(address(pid, str(channel), side))
        except OSError as exc:
            self._socket.close()
            raise can.CanInitializationError(
                f"sim_link channel {channel!r} ({side}) is already open in process {pid}"
            ) from exc
        # Sending from a socket of its own, never blocking: recv's timeouts do not apply to it,
        # and a frame the other side has no room for is dropped, as a CAN controller's full
        # receive FIFO drops it (the kernel queues only 10 datagrams by default).
        self._sender = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sender.setblocking(False)
        self.frames_dropped = 0
        self.channel_info = f"sim_link {channel} ({side} side of process {pid})"
        self._channel = str(channel)
        kwargs.pop("bitrate", None)  # a link has no bit timing
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = EXTENDED_ID if msg.is_extended_id else 0
        sent_ns = round(msg.timestamp * 1e9) if msg.timestamp > 0 else time.time_ns()
        frame = FRAME.pack(msg.arbitration_id, flags, msg.dlc, bytes(msg.data), sent_ns)
        try:
            self._sender.sendto(frame, self._peer)
        except (ConnectionRefusedError, FileNotFoundError):
            pass  # nobody on the other side yet: the frame is lost, as on an empty bus
        except BlockingIOError:
            self.frames_dropped += 1
        except OSError as exc:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._socket.settimeout(timeout)
        try:
            frame = self._socket.recv(FRAME.size)
        except (TimeoutError, BlockingIOError):  # BlockingIOError: a timeout of 0, nothing queued
            return None, False
        except OSError as exc:
            raise can.CanOperationError(f"{self.channel_info}: receive failed: {exc}") from exc
        arbitration_id, flags, dlc, data, sent_ns = FRAME.unpack(frame)
        message = can.Message(
            timestamp=sent_ns / 1e9,
            arbitration_id=arbitration_id,
            is_extended_id=bool(flags & EXTENDED_ID),
            dlc=dlc,
            data=data[:dlc],
            channel=self._channel,
            is_rx=True,
        )
        return message, False

    def fileno(self) -> int:
        return self._socket.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._socket.close()
        self._sender.close()
