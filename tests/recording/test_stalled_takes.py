"""Takes a stall of the machine spoiled, on the converter's and validation's own limits: a gap
in the joints over max_robot_gap_ms, or more frames lost than a camera may miss. `raiden demo`
records such a take again (tests/flows/test_cli.py runs the demo)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np

from raiden_platform.recording.after_commit import CommittedEpisode
from raiden_platform.recording.controls import ScriptedControls
from raiden_platform.recording.stalled_takes import Retakes, stall_problems
from tests.fixtures.episodes import RecordedEpisodes


def _take(fixture_episodes: RecordedEpisodes, tmp_path: Path) -> Path:
    (raw,) = fixture_episodes.copy_to(tmp_path)[:1]
    return raw


def _stall_joints(raw: Path, at: int, gap_ns: int) -> None:
    with np.load(raw / "robot_data.npz") as robot:
        arrays = {key: robot[key] for key in robot.files}
    arrays["timestamps"] = arrays["timestamps"].copy()
    arrays["timestamps"][at:] += gap_ns
    np.savez(raw / "robot_data.npz", **arrays)


def test_a_clean_take_has_no_problem(fixture_episodes: RecordedEpisodes, tmp_path: Path) -> None:
    assert stall_problems(_take(fixture_episodes, tmp_path), 50.0, 3) == []


def test_a_gap_in_the_joints_or_lost_frames(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = _take(fixture_episodes, tmp_path)
    _stall_joints(raw, at=40, gap_ns=120_000_000)
    metadata = json.loads((raw / "metadata.json").read_text())
    camera = metadata["cameras"][0]
    metadata["grab_errors"][camera] = 5
    (raw / "metadata.json").write_text(json.dumps(metadata))
    problems = stall_problems(raw, 50.0, 3)
    assert len(problems) == 2
    assert problems[0].startswith("a 1") and "ms gap in its joints (limit 50 ms)" in problems[0]
    assert problems[1] == f"{camera} lost 5 frames (limit 3)"
    assert stall_problems(raw, 200.0, 5) == []  # within the limits: not a stall


def test_retakes_ask_for_one_more_take_each_up_to_the_limit(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = _take(fixture_episodes, tmp_path)
    _stall_joints(raw, at=10, gap_ns=80_000_000)
    controls = ScriptedControls(1, 1.0)
    said: list[str] = []
    retakes = Retakes(50.0, 3, limit=2, add_take=controls.add_episode, on_event=said.append)
    takes = [CommittedEpisode(uuid.uuid4(), "pick_cube", i, "sim", raw) for i in range(3)]
    for take in takes:
        retakes(take)
    assert controls.remaining == 3  # 1 asked for, 2 retakes; the third stall is kept
    assert list(retakes.stalled) == takes[:2]
    assert said[0].startswith("pick_cube/0000: a ") and said[0].endswith("recording it again")
