"""The motor simulator in a process of its own, answering the drivers over `sim_link` buses.

In the drivers' process the simulator took more of Python's GIL than the drivers themselves
(about 0.45 of a core for four arms), and every millisecond it held the lock was a
millisecond the 100 Hz teleop and recording loops could not run. Real motors answer from
their own microcontrollers; in a child process the simulator likewise runs beside the
drivers instead of taking turns with them. Control messages (press a handle button, report
CPU, stop) are JSON over a pipe; no data is pickled.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

from pydantic import TypeAdapter

from raiden_platform.devices.config import ArmConfig
from raiden_platform.errors import DeviceError

logger = logging.getLogger(__name__)

INTERFACE = "sim_link"
START_TIMEOUT_S = 30.0
CALL_TIMEOUT_S = 5.0
_ARMS: TypeAdapter[list[ArmConfig]] = TypeAdapter(list[ArmConfig])


def _serve(conn: Connection, arms_json: str, seed: int, latency_s: float, host_pid: int) -> None:
    from raiden_platform.devices.sim.rig import RigSimulator
    from raiden_platform.pacing import prepare_for_control_loops

    # Ctrl-C reaches the whole process group; the drivers' process decides when to stop,
    # so the motors must not vanish under arms that are still enabled.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        simulator = RigSimulator(
            _ARMS.validate_json(arms_json), seed=seed, latency_s=latency_s,
            interface=INTERFACE, bus_options={"side": "device", "host_pid": host_pid},
        ).start()  # fmt: skip
    except Exception as exc:
        conn.send_bytes(json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode())
        return
    prepare_for_control_loops()
    conn.send_bytes(json.dumps({"ready": True}).encode())
    try:
        while True:
            try:
                request = json.loads(conn.recv_bytes())
            except EOFError:  # the drivers' process is gone
                return
            command = request["command"]
            if command == "press":
                simulator.press(request["button"], request["duration_s"])
                conn.send_bytes(b"{}")
            elif command == "cpu":
                conn.send_bytes(json.dumps({"cpu_s": time.process_time()}).encode())
            elif command == "stop":
                return
            else:
                conn.send_bytes(json.dumps({"error": f"unknown command {command!r}"}).encode())
    finally:
        simulator.stop()


class MotorSimulatorProcess:
    """The simulated motors of the given `sim_link` arms, answering from a child process."""

    in_this_process = False

    def __init__(self, arms: Sequence[ArmConfig], *, seed: int = 0, latency_s: float = 0.0) -> None:
        self.arms = [a for a in arms if a.interface == INTERFACE]
        self.seed = seed
        self.latency_s = latency_s
        self._conn: Connection | None = None
        self._process: BaseProcess | None = None

    def start(self) -> MotorSimulatorProcess:
        context = mp.get_context("spawn")  # fork would copy the parent's threads' locks
        parent, child = context.Pipe()
        arms_json = _ARMS.dump_json(self.arms).decode()
        self._process = context.Process(
            target=_serve, args=(child, arms_json, self.seed, self.latency_s, os.getpid()),
            name="motor-simulator", daemon=True,
        )  # fmt: skip
        self._process.start()
        child.close()
        self._conn = parent
        if not parent.poll(START_TIMEOUT_S):
            self.stop()
            raise DeviceError(f"motor simulator did not start within {START_TIMEOUT_S:.0f} s")
        try:
            reply = json.loads(parent.recv_bytes())
        except EOFError:
            reply = {"error": f"its process exited with code {self._process.exitcode}"}
        if "error" in reply:
            self.stop()
            raise DeviceError(f"motor simulator failed to start: {reply['error']}")
        logger.debug("motor simulator (pid %d) answering on %s", self._process.pid,
                     ", ".join(a.channel for a in self.arms))  # fmt: skip
        return self

    def _call(self, command: str, **fields: Any) -> dict[str, Any]:
        if self._conn is None:
            raise DeviceError("motor simulator is not running")
        try:
            self._conn.send_bytes(json.dumps({"command": command, **fields}).encode())
            if not self._conn.poll(CALL_TIMEOUT_S):
                raise DeviceError(f"motor simulator did not answer {command!r} within "
                                  f"{CALL_TIMEOUT_S:.0f} s")  # fmt: skip
            reply: dict[str, Any] = json.loads(self._conn.recv_bytes())
        except (EOFError, OSError) as exc:
            raise DeviceError(f"motor simulator process died ({exc})") from exc
        if "error" in reply:
            raise DeviceError(f"motor simulator: {reply['error']}")
        return reply

    def press(self, button: str, duration_s: float = 0.15) -> None:
        """Press a handle button on every simulated leader now (keyboard input, tests)."""
        self._call("press", button=button, duration_s=duration_s)

    def cpu_s(self) -> float:
        """CPU time of the whole simulator process so far."""
        return float(self._call("cpu")["cpu_s"])

    def stop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(OSError):  # already gone
                self._conn.send_bytes(json.dumps({"command": "stop"}).encode())
        if self._process is not None:
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
