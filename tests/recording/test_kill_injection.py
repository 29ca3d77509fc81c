from __future__ import annotations

import os
import random
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from tests.recording.kill_injection import run_once, small_rig_file


@pytest.mark.slow
def test_sigkill_mid_episode_loses_at_most_a_second(tmp_path: Path) -> None:
    runner = CliRunner()
    for args in (["db", "upgrade"], ["task", "add", "pick_cube", "-i", "x"],
                 ["teacher", "add", "ada"]):  # fmt: skip
        assert runner.invoke(app, args).exit_code == 0
    rig = small_rig_file(tmp_path)
    rng = random.Random(11)
    for _ in range(2):  # bench/kill_bench.py kills 20 times; two keep the suite's time
        result = run_once(Path.cwd(), rig, rng, dict(os.environ))
        # Lost joint data: time recorded before the kill minus what was recovered. The
        # recorder starts a moment after "recording" is printed, so this over-counts a bit.
        assert result.killed_after_s - result.recovered_s <= 1.0, result
    status = runner.invoke(app, ["status", "--json", "--state", "incomplete"]).stdout
    assert '"total": 2' in status
