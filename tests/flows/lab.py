"""A lab on loopback for the work-pool test: processes each in a process group of its own, with
their output in log files, the Prefect API they share (over plain HTTP, so the test process's
own Prefect settings do not matter), and teardown that leaves nothing running."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]

#: The lab's raiden.toml. The simulated rig's recorder can stall on a loaded machine (a joint
#: gap, a dropped frame, a slow loop); how such a recording is judged is tested elsewhere, so
#: here those checks warn instead of failing the episode (docs/processing.md says so).
LAB_SETTINGS = """\
[validation]
max_robot_gap_ms = 1000.0

[validation.severity]
dropped_frames = "warning"
sync_error_p99_ms = "warning"
sync_error_max_ms = "warning"
robot_rate_hz = "warning"
joint_coverage = "warning"
"""
T = TypeVar("T")

#: Runs a command with SIGINT at its default. A worker stops on SIGTERM by sending itself
#: SIGINT, which does nothing when SIGINT was ignored by whoever started pytest (a script's
#: `cmd &`), since children inherit that (prefect-notes §6).
SIGINT_DEFAULT = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.argv[1], sys.argv[1:])"
)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _started(pid: int) -> str | None:
    """The start time of process `pid` (so a reused pid is never signalled), or None."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _descendants(pid: int) -> list[tuple[int, str]]:
    """Every process below `pid`, with its start time: flow runs get sessions of their own, so
    a signal to the worker's process group does not reach them."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], list(children.get(pid, []))
    while todo:
        child = todo.pop()
        if (started := _started(child)) is not None:
            found.append((child, started))
        todo += children.get(child, [])
    return found


@dataclass
class Lab:
    """The processes of one lab (each in a process group of its own, its output in a log file
    under `root`) and the Prefect API they share."""

    root: Path
    env: dict[str, str]
    api_url: str
    server_db_url: str
    processes: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    services: set[str] = field(default_factory=set)  # those that run until stopped
    stopped: dict[str, bool] = field(default_factory=dict)  # name -> stopped by SIGTERM
    marks: list[tuple[str, float]] = field(default_factory=lambda: [("", time.monotonic())])

    def mark(self, phase: str) -> None:
        self.marks.append((phase, time.monotonic()))

    def timings(self) -> str:
        steps = zip(self.marks, self.marks[1:], strict=False)
        return ", ".join(f"{phase} {end - start:.1f} s" for (_, start), (phase, end) in steps)

    def start(self, name: str, *argv: str, cwd: Path = REPO, **env: str) -> subprocess.Popen[bytes]:
        """Start a service: it runs until stopped, and its exit fails every wait_for."""
        self.services.add(name)
        return self._spawn(name, argv, env, cwd)

    def _spawn(
        self,
        name: str,
        argv: tuple[str, ...],
        env: dict[str, str],
        cwd: Path = REPO,
        unset: tuple[str, ...] = (),
    ) -> subprocess.Popen[bytes]:
        environment = {k: v for k, v in {**self.env, **env}.items() if k not in unset}
        with (self.root / f"{name}.log").open("wb") as log:
            process = subprocess.Popen(
                [sys.executable, "-c", SIGINT_DEFAULT, *argv], cwd=cwd, env=environment,
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip
        self.processes[name] = process
        return process

    def run(self, name: str, *argv: str, timeout_s: float, cwd: Path = REPO,
            unset: tuple[str, ...] = (), **env: str) -> str:  # fmt: skip
        """Run a command to its end (`unset`: variables of the lab it does not get); its
        output, or a failure with the logs."""
        process = self._spawn(name, argv, env, cwd, unset)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.stop(name)
            pytest.fail(f"`{' '.join(argv[1:])}` did not finish in {timeout_s:g} s")
        output = self.log(name)
        assert process.returncode == 0, f"`{' '.join(argv[1:])}` exited {process.returncode}"
        return output

    def log(self, name: str, lines: int | None = None) -> str:
        text = (self.root / f"{name}.log").read_text(errors="replace")
        return text if lines is None else "\n".join(text.splitlines()[-lines:])

    def tails(self, lines: int = 40) -> str:
        return "\n".join(f"----- {name}.log (last {lines} lines) -----\n{self.log(name, lines)}"
                         for name in self.processes)  # fmt: skip

    def check_running(self, *names: str) -> None:
        for name in names:
            if (code := self.processes[name].poll()) is not None:
                pytest.fail(f"{name} exited with {code}")

    def stop(self, *names: str, timeout_s: float = 30.0) -> None:
        """SIGTERM to each process group, SIGKILL to what is left after `timeout_s`, then to
        any descendant still alive."""
        names = names or tuple(self.processes)
        running = {n: self.processes[n] for n in names if self.processes[n].poll() is None}
        below = {n: _descendants(p.pid) for n, p in running.items()}
        for process in running.values():
            with suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name, process in running.items():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
                self.stopped[name] = True
            except subprocess.TimeoutExpired:
                self.stopped[name] = False
                with suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGKILL)
                process.wait(30)
        for pid, started in (d for found in below.values() for d in found):
            if _started(pid) == started:
                with suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)

    @contextmanager
    def reporting(self) -> Iterator[None]:
        """On any failure, print the tail of every log (pytest shows it under the failure)."""
        try:
            yield
        except BaseException:
            print(self.tails())
            raise

    def api(self, method: str, path: str, body: Any = None) -> Any:
        with httpx.Client(base_url=self.api_url, timeout=30) as client:
            response = client.request(method, path, json=body)
        response.raise_for_status()
        return response.json() if response.content else None

    def flow_runs(self, deployment_id: str) -> list[dict[str, Any]]:
        filter_ = {"flow_runs": {"deployment_id": {"any_": [deployment_id]}}, "limit": 50}
        found: list[dict[str, Any]] = self.api("POST", "/flow_runs/filter", filter_)
        return found

    def wait_for(self, what: str, condition: Callable[[], T | None], timeout_s: float) -> T:
        """Poll `condition` until it returns something, with the long-running processes up."""
        deadline = time.monotonic() + timeout_s
        error: Exception | None = None
        while True:
            self.check_running(*self.services)
            try:
                if (value := condition()) is not None:
                    return value
            except httpx.HTTPError as exc:  # not listening yet, or busy
                error = exc
            if time.monotonic() > deadline:
                last = f" (last API error: {error!r})" if error else ""
                pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}{last}")
            time.sleep(0.5)
