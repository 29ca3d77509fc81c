"""`raiden record` as a user runs it: unattended through the CLI, and interactively through a
pseudo-terminal (keys: Enter starts and stops, s/f/p give the verdict, q quits)."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from tests.recording.kill_injection import small_rig_file

runner = CliRunner()


def _small_rig(tmp_path: Path) -> Path:
    """One leader/follower pair and one small camera, on channels of this test alone."""
    return small_rig_file(tmp_path)


def _prepare() -> None:
    for args in (["db", "upgrade"], ["task", "add", "pick_cube", "-i", "pick it"],
                 ["teacher", "add", "ada"]):  # fmt: skip
        assert runner.invoke(app, args).exit_code == 0


def test_unattended_recording(tmp_path: Path) -> None:
    _prepare()
    result = runner.invoke(app, ["record", "--rig", str(_small_rig(tmp_path)), "--task",
                                 "pick_cube", "--teacher", "ada", "--episodes", "2",
                                 "--duration", "0.6", "--verdict", "failure"])  # fmt: skip
    assert result.exit_code == 0, result.output
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert status["total"] == 2
    assert {e["verdict"] for e in status["episodes"]} == {"failure"}
    assert {e["episode_index"] for e in status["episodes"]} == {0, 1}


def test_unknown_task_is_one_line(tmp_path: Path) -> None:
    _prepare()
    result = runner.invoke(app, ["record", "--rig", str(_small_rig(tmp_path)), "--task", "nope",
                                 "--teacher", "ada", "--episodes", "1"])  # fmt: skip
    assert result.exit_code == 2 and "unknown task 'nope'" in result.stderr


class _Terminal:
    """Reads a pseudo-terminal's output; `expect` consumes up to and including `text`, so text
    that arrived with an earlier read is not lost."""

    def __init__(self, fd: int, pid: int = 0) -> None:
        self.fd = fd
        self.pid = pid
        self.buffer = ""

    def expect(self, text: str, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"did not see {text!r}; got:\n{self.buffer}")
            ready, _, _ = select.select([self.fd], [], [], remaining)
            if ready:
                try:
                    self.buffer += os.read(self.fd, 4096).decode(errors="replace")
                except OSError:  # the other side closed
                    raise AssertionError(f"closed before {text!r}:\n{self.buffer}") from None
        self.buffer = self.buffer.split(text, 1)[1]

    def send(self, keys: bytes) -> None:
        os.write(self.fd, keys)


@contextmanager
def _interactive_record(rig: Path, exit_status: int = 0) -> Iterator[_Terminal]:
    """`raiden record` (interactive) on a pseudo-terminal; on exit it must have ended with
    `exit_status` (0: quit cleanly)."""
    main_fd, child_fd = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, "-m", "raiden_platform.cli", "record", "--rig", str(rig),
         "--task", "pick_cube", "--teacher", "ada"],
        stdin=child_fd, stdout=child_fd, stderr=child_fd,
        env={**os.environ, "COLUMNS": "200"}, cwd=Path.cwd(),
    )  # fmt: skip
    os.close(child_fd)
    try:
        yield _Terminal(main_fd, process.pid)
        assert process.wait(timeout=30) == exit_status
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        os.close(main_fd)


@pytest.mark.slow
def test_interactive_recording_through_a_terminal(tmp_path: Path) -> None:
    _prepare()
    with _interactive_record(_small_rig(tmp_path)) as terminal:
        terminal.expect("ready: start an episode")
        terminal.send(b"\n")
        terminal.expect("recording: stop")
        time.sleep(0.5)
        terminal.send(b"\n")
        terminal.expect("verdict:")
        terminal.send(b"s")
        terminal.expect("saved pick_cube/0000: success")
        terminal.expect("ready: start an episode")
        terminal.send(b"q")
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["verdict"] for e in status["episodes"]] == ["success"]


@pytest.mark.slow
def test_simulated_handle_buttons_from_keys(tmp_path: Path) -> None:
    """t and b press the simulated leader's buttons: start, stop and verdict all travel the
    real path from the handle report over CAN to the controls."""
    _prepare()
    with _interactive_record(_small_rig(tmp_path)) as terminal:
        terminal.expect("ready: start an episode")
        terminal.send(b"t")
        terminal.expect("recording: stop")
        time.sleep(0.6)
        terminal.send(b"t")
        terminal.expect("verdict:")
        time.sleep(0.3)
        terminal.send(b"b")  # bottom button = failure
        terminal.expect("saved pick_cube/0000: failure")
        terminal.expect("ready: start an episode")
        terminal.send(b"q")


@pytest.mark.slow
def test_simulated_bottom_button_while_recording_stops_as_failure(tmp_path: Path) -> None:
    _prepare()
    with _interactive_record(_small_rig(tmp_path)) as terminal:
        terminal.expect("ready: start an episode")
        terminal.send(b"t")
        terminal.expect("recording: stop")
        time.sleep(0.6)
        terminal.send(b"b")  # stops and fails it: no verdict question
        terminal.expect("verdict: failure (given by the bottom button")
        terminal.expect("saved pick_cube/0000: failure")
        terminal.expect("ready: start an episode")
        terminal.send(b"q")
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["verdict"] for e in status["episodes"]] == ["failure"]


def test_a_camera_that_is_not_there_is_one_line_naming_it(tmp_path: Path) -> None:
    _prepare()
    rig = _small_rig(tmp_path)
    text = rig.read_text().replace('type = "sim"', 'type = "realsense"')
    text = text.replace('serial = "sim-kill-1"', 'serial = "123456789012"')
    rig.write_text(text)
    result = runner.invoke(app, ["record", "--rig", str(rig), "--task", "pick_cube",
                                 "--teacher", "ada", "--episodes", "1"])  # fmt: skip
    assert result.exit_code == 2, result.output
    line = result.stderr.strip()
    assert line.count("\n") == 0 and "123456789012" in line and "scene" in line


@pytest.mark.slow
def test_e_is_a_soft_estop_that_keeps_the_episode_and_ends_the_session(tmp_path: Path) -> None:
    _prepare()
    with _interactive_record(_small_rig(tmp_path), exit_status=1) as terminal:
        terminal.expect("ready: start an episode")
        terminal.send(b"\n")
        terminal.expect("e: e-stop")
        time.sleep(0.5)
        terminal.send(b"e")
        terminal.expect("(incomplete: e-stop: soft e-stop by the operator (the e key))")
        terminal.expect("session ended by the soft e-stop")
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["recording_state"] for e in status["episodes"]] == ["incomplete"]


@pytest.mark.slow
def test_sigterm_stops_the_session_as_ctrl_c_does(tmp_path: Path) -> None:
    """A supervisor's SIGTERM: the episode being recorded is kept as incomplete, the follower
    goes home, and the command ends with one line saying why."""
    _prepare()
    process = subprocess.Popen(
        [sys.executable, "-m", "raiden_platform.cli", "record", "--rig", str(_small_rig(tmp_path)),
         "--task", "pick_cube", "--teacher", "ada", "--episodes", "1", "--duration", "60"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    try:
        assert process.stdout is not None
        for line in process.stdout:
            if "recording pick_cube/0000" in line:
                break
        time.sleep(1.0)
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, output  # as Ctrl-C
    assert "(incomplete: fault: stopped by SIGTERM)" in output
    assert (
        "error: stopped by SIGTERM while recording: pick_cube/0000 kept as incomplete in" in output
    )
    assert "Traceback" not in output
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["recording_state"] for e in status["episodes"]] == ["incomplete"]
