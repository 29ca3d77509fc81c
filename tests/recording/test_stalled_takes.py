"""Takes a stall of the machine spoiled, on the converter's and validation's own limits: a gap
in the joints over max_robot_gap_ms, more frames lost than a camera may miss, or cameras and
joints that overlap for too short a window. `raiden demo` records such a take again
(tests/flows/test_cli.py runs the demo; tests/conversion/test_pipeline.py checks that the
window is the converter's)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np

from raiden_platform.episode import RawMetadata
from raiden_platform.recording.after_commit import CommittedEpisode
from raiden_platform.recording.controls import ScriptedControls
from raiden_platform.recording.stalled_takes import (
    Retakes,
    common_window_ns,
    on_reference_clock,
    stall_problems,
)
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


def _shift_joints(raw: Path, by_ns: int) -> None:
    with np.load(raw / "robot_data.npz") as robot:
        arrays = {key: robot[key] for key in robot.files}
    arrays["timestamps"] = arrays["timestamps"] + by_ns
    np.savez(raw / "robot_data.npz", **arrays)


def _metadata(raw: Path) -> RawMetadata:
    return RawMetadata.model_validate_json((raw / "metadata.json").read_text())


def _robot_ns(raw: Path) -> np.ndarray:
    with np.load(raw / "robot_data.npz") as robot:
        return np.asarray(robot["timestamps"], dtype=np.int64)


def test_a_clean_take_has_no_problem(fixture_episodes: RecordedEpisodes, tmp_path: Path) -> None:
    raw = _take(fixture_episodes, tmp_path)
    assert stall_problems(raw, 50.0, 3) == []
    window = common_window_ns(_metadata(raw), robot := _robot_ns(raw))
    assert window is not None  # the cameras cover the joints, but for their first frames
    assert window[1] - window[0] > 0.9 * (robot[-1] - robot[0])


def test_cameras_and_joints_that_barely_overlap(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    """No gap, no frame lost, and yet one grid time for the converter (CI: a demo take)."""
    raw = _take(fixture_episodes, tmp_path)
    metadata, robot = _metadata(raw), _robot_ns(raw)
    cameras_end = min(on_reference_clock(metadata, camera, last)
                      for camera, (_, last) in metadata.camera_frame_span_ns.items())  # fmt: skip
    _shift_joints(raw, cameras_end - int(robot[0]) - 40_000_000)  # 40 ms left in common
    (problem,) = stall_problems(raw, 50.0, 3)
    joints_ms = (robot[-1] - robot[0]) / 1e6
    assert problem == (f"its cameras and joints all have data for 40 ms of its {joints_ms:.0f} "
                       f"ms of joints (need {joints_ms / 2:.0f} ms)")  # fmt: skip


def test_a_camera_whose_frames_end_early(
    fixture_episodes: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = _take(fixture_episodes, tmp_path)
    metadata = json.loads((raw / "metadata.json").read_text())
    camera = metadata["cameras"][-1]
    first, _ = metadata["camera_frame_span_ns"][camera]
    window = common_window_ns(_metadata(raw), _robot_ns(raw))
    assert window is not None
    start = window[0]
    # Its last frame a tenth of a second into the joints, on its own clock.
    moved = on_reference_clock(_metadata(raw), camera, first) - first
    metadata["camera_frame_span_ns"][camera] = [first, int(start) + 100_000_000 - moved]
    (raw / "metadata.json").write_text(json.dumps(metadata))
    (problem,) = stall_problems(raw, 50.0, 3)
    assert problem.startswith("its cameras and joints all have data for 100 ms of its ")
    del metadata["camera_frame_span_ns"]  # a take recorded before spans were kept: no window
    (raw / "metadata.json").write_text(json.dumps(metadata))
    assert stall_problems(raw, 50.0, 3) == []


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
