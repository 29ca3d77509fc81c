"""`raiden record` with a `[pedal]` table, on a pseudo-terminal: the pedal is a fake input
device (tests/fakes/input_device.py) that the test presses while the recorder runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from tests.cli.test_record import _interactive_record, _prepare, _small_rig
from tests.fakes.input_device import KEY_A, KEY_B, FakeInputDevices

runner = CliRunner()


def _rig_with_pedal(tmp_path: Path, table: str) -> Path:
    rig = _small_rig(tmp_path)
    rig.write_text(rig.read_text() + "\n" + table)
    return rig


@pytest.mark.slow
def test_the_pedal_starts_stops_and_gives_the_verdict(tmp_path: Path) -> None:
    pedal = FakeInputDevices(tmp_path / "input")
    _prepare()
    try:
        with _interactive_record(_rig_with_pedal(tmp_path, pedal.toml())) as terminal:
            terminal.expect("foot pedal ready")
            terminal.expect("ready: start an episode with the top button, the left pedal")
            pedal.press(KEY_A)
            terminal.expect("recording: stop")
            time.sleep(0.5)
            pedal.press(KEY_B)  # stops and marks success
            terminal.expect("saved pick_cube/0000: success")
            terminal.expect("ready: start an episode")
            terminal.send(b"q")
    finally:
        pedal.unplug()
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["verdict"] for e in status["episodes"]] == ["success"]


def test_a_required_pedal_that_is_absent_is_one_line(tmp_path: Path) -> None:
    _prepare()
    pedal = FakeInputDevices(tmp_path / "input")
    table = pedal.toml() + 'name = "Logitech"\nrequired = true\n'
    pedal.unplug()
    # In a child process with a deadline: were the pedal ignored, it would wait for a start.
    result = subprocess.run(
        [sys.executable, "-m", "raiden_platform.cli", "record", "--rig",
         str(_rig_with_pedal(tmp_path, table)), "--task", "pick_cube", "--teacher", "ada"],
        stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60,
        env={**os.environ, "COLUMNS": "300"},
    )  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    # Before it, the rig's own INFO lines (the rig opens first); the error is the one last line.
    assert "Traceback" not in result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("error: foot pedal") and "'Logitech'" in line
