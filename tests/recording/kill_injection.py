"""Kill the recorder with SIGKILL at random instants and check that nothing committed is lost
and every killed episode is recovered with at most `max_loss_s` of joint data missing.
Shared by tests/recording/test_kill_injection.py and bench/kill_bench.py."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from raiden_platform import episode as layout
from raiden_platform.recording.episode_writer import verify_manifest

RECORDING = re.compile(rb"recording (\S+)/(\d{4})")


def small_rig_file(directory: Path, cameras_in_own_process: bool = False) -> Path:
    tag = uuid.uuid4().hex[:6]
    rig = directory / f"rig-{tag}.toml"
    rig.write_text(f"""
name = "sim-kill"
reference_camera = "scene"
cameras_in_own_process = {str(cameras_in_own_process).lower()}
[teleop]
home_duration_s = 0.3
[[arms]]
name = "leader_left"
role = "leader"
side = "left"
interface = "virtual"
channel = "kill-{tag}-l"
control_rate_hz = 100
[[arms]]
name = "follower_left"
role = "follower"
side = "left"
interface = "virtual"
channel = "kill-{tag}-f"
gripper_motor = "DM4310"
control_rate_hz = 100
[[cameras]]
name = "scene"
type = "sim"
role = "scene"
serial = "sim-kill-1"
width = 160
height = 120
""")
    return rig


@dataclass
class KillResult:
    killed_after_s: float
    recovered_s: float
    committed_ok: int


def run_once(workdir: Path, rig: Path, rng: random.Random, env: dict[str, str]) -> KillResult:
    """Start `raiden record`, SIGKILL it mid-episode, then run `raiden recover`."""
    process = subprocess.Popen(
        [sys.executable, "-m", "raiden_platform.cli", "record", "--rig", str(rig), "--task",
         "pick_cube", "--teacher", "ada", "--episodes", "50", "--duration", "1.5"],
        cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    assert process.stdout is not None
    episodes_started = 0
    target = rng.randint(1, 3)  # kill during the 1st to 3rd episode
    started_at = 0.0
    buffer = b""
    deadline = time.monotonic() + 120
    while episodes_started < target:
        line = process.stdout.readline()
        if not line:
            raise AssertionError(f"recorder ended early: {buffer.decode(errors='replace')}")
        buffer += line
        if RECORDING.search(line):
            episodes_started += 1
            started_at = time.monotonic()
        assert time.monotonic() < deadline
    time.sleep(rng.uniform(0.2, 1.3))
    killed_after = time.monotonic() - started_at
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    process.stdout.close()
    recover = subprocess.run(
        [sys.executable, "-m", "raiden_platform.cli", "recover"], cwd=workdir, env=env,
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert recover.returncode == 0, recover.stdout + recover.stderr
    data_dir = workdir / "data"
    quarantine = sorted((data_dir / layout.QUARANTINE_DIR / "pick_cube").iterdir(),
                        key=lambda p: p.stat().st_mtime)  # fmt: skip
    newest = quarantine[-1]
    assert verify_manifest(newest) == []
    metadata = json.loads((newest / layout.METADATA_FILE).read_text())
    committed = 0
    for index in layout.existing_indices(data_dir, "pick_cube"):
        directory = layout.episode_dir(data_dir, "pick_cube", index)
        assert verify_manifest(directory) == [], directory
        committed += 1
    return KillResult(killed_after, float(metadata["duration_s"]), committed)
