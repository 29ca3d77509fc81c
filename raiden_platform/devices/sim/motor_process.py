"""The motor simulator in a process of its own, answering the drivers over `sim_link` buses.

In the drivers' process the simulator took more of Python's GIL than the drivers themselves
(about 0.45 of a core for four arms), and every millisecond it held the lock was a
millisecond the 100 Hz teleop and recording loops could not run. Real motors answer from
their own microcontrollers; in a child process the simulator likewise runs beside the
drivers instead of taking turns with them. Control messages (press a handle button, report
CPU, stop) are JSON over a pipe (`pipe_child`); no data is pickled.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

from pydantic import TypeAdapter

from raiden_platform.devices.config import ArmConfig
from raiden_platform.devices.pipe_child import PipeChild, report_started, serve_requests
from raiden_platform.errors import DeviceError

logger = logging.getLogger(__name__)

INTERFACE = "sim_link"
START_TIMEOUT_S = 30.0
CALL_TIMEOUT_S = 5.0
_ARMS: TypeAdapter[list[ArmConfig]] = TypeAdapter(list[ArmConfig])


def _serve(conn: Connection, arms_json: str, seed: int, latency_s: float, host_pid: int,
           states: str | None) -> None:  # fmt: skip
    from raiden_platform.devices.sim.rig import RigSimulator
    from raiden_platform.pacing import prepare_for_control_loops

    # Ctrl-C reaches the whole process group; the drivers' process decides when to stop,
    # so the motors must not vanish under arms that are still enabled.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        simulator = RigSimulator(
            _ARMS.validate_json(arms_json), seed=seed, latency_s=latency_s,
            interface=INTERFACE, bus_options={"side": "device", "host_pid": host_pid},
            states=states,
        ).start()  # fmt: skip
    except Exception as exc:
        report_started(conn, exc)
        return
    prepare_for_control_loops()

    def handle(command: str, args: dict[str, Any]) -> Any:
        if command == "press":
            simulator.press(args["button"], args["duration_s"])
            return None
        if command == "cpu":
            return time.process_time()
        if command == "stop":
            return None
        raise ValueError(f"unknown command {command!r}")

    try:
        report_started(conn)
        serve_requests(conn, handle, last="stop")
    except OSError:
        return  # the drivers' process is gone
    finally:
        simulator.stop()


class MotorSimulatorProcess:
    """The simulated motors of the given `sim_link` arms, answering from a child process."""

    in_this_process = False

    def __init__(self, arms: Sequence[ArmConfig], *, seed: int = 0, latency_s: float = 0.0,
                 states: str | None = None) -> None:  # fmt: skip
        """`states`: as RigSimulator's, a `FollowerStates` block's name."""
        self.arms = [a for a in arms if a.interface == INTERFACE]
        self.seed = seed
        self.latency_s = latency_s
        self.states = states
        self._child = PipeChild("motor-simulator", _error)

    def start(self) -> MotorSimulatorProcess:
        arms_json = _ARMS.dump_json(self.arms).decode()
        try:
            self._child.start(_serve, arms_json, self.seed, self.latency_s, os.getpid(),
                              self.states, timeout_s=START_TIMEOUT_S)  # fmt: skip
        except DeviceError as exc:
            self.stop()
            raise DeviceError(f"motor simulator failed to start: {_reason(exc)}") from exc
        logger.debug("motor simulator (pid %s) answering on %s", self._child.pid,
                     ", ".join(a.channel for a in self.arms))  # fmt: skip
        return self

    def press(self, button: str, duration_s: float = 0.15) -> None:
        """Press a handle button on every simulated leader now (keyboard input, tests)."""
        self._child.call("press", CALL_TIMEOUT_S, button=button, duration_s=duration_s)

    def cpu_s(self) -> float:
        """CPU time of the whole simulator process so far."""
        return float(self._child.call("cpu", CALL_TIMEOUT_S))

    def stop(self) -> None:
        self._child.stop("stop", CALL_TIMEOUT_S)


def _error(message: str) -> DeviceError:
    return DeviceError(f"motor simulator: {message}")


def _reason(exc: DeviceError) -> str:
    return str(exc).removeprefix("motor simulator: ")
