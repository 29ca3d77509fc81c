from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy.orm import Session, sessionmaker
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeFile
from raiden_platform.db.states import ProcessingState, RecordingState
from raiden_platform.errors import EpisodeDataError, EpisodeIndexTakenError
from raiden_platform.kinematics.calibration import calibration_json
from raiden_platform.recording import registration
from raiden_platform.recording.upstream_db import UpstreamDatabase
from raiden_platform.recording.upstream_import import (
    import_directory,
    import_episode,
    robot_clock_problem,
)
from tests.fixtures.calibration_files import HAND_EYE, LEFT_FROM_RIGHT, SCENE, known_calibration
from tests.fixtures.episodes import RecordedEpisodes
from tests.fixtures.upstream import make_upstream_episode, write_upstream_db


def _files(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _tiny_upstream_episode(root: Path, task: str, index: int, *, step_clock: bool = False) -> Path:
    directory = root / task / f"{index:04d}"
    (directory / "cameras").mkdir(parents=True)
    (directory / "metadata.json").write_text(json.dumps({
        "task_name": task, "task_instruction": "put the cup away",
        "timestamp": "2026-03-01T10:00:30.5", "duration_s": 30.0, "robot_frames": 300,
        "robot_hz": 100.0, "cameras": ["scene"], "camera_fps": 30, "control": "leader",
        "complete": True, "converted": False,
        "camera_start_times_ns": {"scene": 1_700_000_000_000_000_000},
        "realsense_clock_offsets": {"scene": 12345},
    }))  # fmt: skip
    t = np.arange(300, dtype=np.int64) * 10_000_000
    if step_clock:  # upstream's bug: a RealSense reference gives a 30 Hz step function
        t = (t // 33_333_333) * 33_333_333
    np.savez(directory / "robot_data.npz", timestamps=t,
             follower_l_joint_pos=np.zeros((300, 6)))  # fmt: skip
    (directory / "cameras" / "scene.bag").write_bytes(b"#ROSBAG V2.0 fake")
    return directory


def test_step_function_clock_is_detected() -> None:
    good = np.arange(100, dtype=np.int64) * 10_000_000
    assert robot_clock_problem(good) is None
    stepped = (good // 33_333_333) * 33_333_333
    problem = robot_clock_problem(stepped)
    assert problem is not None and "33.3 ms steps" in problem
    assert robot_clock_problem(good[::-1]) == "robot timestamps go backwards"


def test_import_registers_without_touching_files_and_refuses_bad_input(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    root, data = tmp_path / "upstream", tmp_path / "data"
    _tiny_upstream_episode(root, "tidy_up", 0)
    _tiny_upstream_episode(root, "tidy_up", 1, step_clock=True)
    no_camera = _tiny_upstream_episode(root, "tidy_up", 2)
    (no_camera / "cameras" / "scene.bag").unlink()
    garbled = _tiny_upstream_episode(root, "tidy_up", 3)
    (garbled / "metadata.json").write_text('{"task_name": "tidy_up", "cameras": [')
    before = _files(root)
    imported = import_directory(sessions, root, data, "imported", "lab-rig")
    assert [(i.index, i.outcome) for i in imported] == [
        (0, "imported"), (1, "failed"), (2, "failed"), (3, "failed")]  # fmt: skip
    assert "RealSense frame clock" in str(imported[1].reason)
    assert "no recording for camera 'scene'" in str(imported[2].reason)
    assert "metadata.json: not valid JSON" in str(imported[3].reason)
    assert _files(root) == before  # upstream's files are never changed
    with session_scope(sessions) as session:
        rows = {e.episode_index: e for e in session.query(Episode)}
        assert rows[0].processing_state is ProcessingState.NONE
        assert rows[0].raw_path == "raw/tidy_up/0000"
        for index in (1, 2, 3):
            assert rows[index].processing_state is ProcessingState.FAILED
            assert rows[index].processing_error.startswith("import: ")
        files = session.query(EpisodeFile).filter_by(episode_id=imported[0].episode_id).all()
        assert {f.relative_path for f in files} == {
            "metadata.json", "robot_data.npz", "cameras/scene.bag"}  # fmt: skip
    again = import_directory(sessions, root, data, "imported", "lab-rig")
    assert [i.outcome for i in again] == ["already"] * 4  # idempotent
    # A failed episode fails conversion with its reason, in one line naming the file.
    with pytest.raises(EpisodeDataError, match=r"refused at import: .*RealSense frame clock"):
        convert_episode(data / "raw" / "tidy_up" / "0001", tmp_path / "out")


def test_a_changed_episode_and_a_taken_index_are_refused_by_name(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    root, data = tmp_path / "upstream", tmp_path / "data"
    first = _tiny_upstream_episode(root, "tidy_up", 0)
    _tiny_upstream_episode(root, "tidy_up", 1)
    import_directory(sessions, root, data, "imported", "lab-rig")
    (first / "cameras" / "scene.bag").write_bytes(b"#ROSBAG V2.0 FAKE")  # same size
    again = import_directory(sessions, root, data, "imported", "lab-rig")
    assert again[0].outcome == "refused" and again[1].outcome == "already"
    assert f"{first / 'cameras' / 'scene.bag'}: content changed since episode tidy_up/0000" in str(
        again[0].reason
    )
    other = _tiny_upstream_episode(tmp_path / "other_lab", "tidy_up", 1)
    with pytest.raises(EpisodeIndexTakenError, match="episode tidy_up/0001 is already taken"):
        import_episode(sessions, other, data, "imported", "lab-rig")


def test_upstream_database_gives_verdict_teacher_and_instruction(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    root = tmp_path / "upstream"
    _tiny_upstream_episode(root, "tidy_up", 0)
    _tiny_upstream_episode(root, "tidy_up", 1)
    db_dir = write_upstream_db(tmp_path / "db", [
        {"task": "tidy_up", "index": 0, "status": "pending", "teacher": "Old Run",
         "instruction": "tidy up the desk", "created_at": "2026-02-01T09:00:00"},
        # upstream wiped and reused 0000 (its §2.7): the newer row is the episode on disk
        {"task": "tidy_up", "index": 0, "status": "success", "teacher": "Grace Hopper",
         "instruction": "tidy up the desk", "created_at": "2026-03-01T10:00:00"},
        {"task": "tidy_up", "index": 1, "status": "failure", "teacher": "Grace Hopper"},
    ])  # fmt: skip
    database = UpstreamDatabase(db_dir)
    import_directory(sessions, root, tmp_path / "data", "imported", "lab-rig",
                     upstream_db=database)  # fmt: skip
    with session_scope(sessions) as session:
        rows = {e.episode_index: e for e in session.query(Episode)}
        assert (rows[0].verdict.value, rows[0].teacher.name) == ("success", "Grace Hopper")
        assert rows[1].verdict.value == "failure"
        assert rows[0].task.instruction == "tidy up the desk"


def test_an_imported_episode_converts_and_validates_like_a_native_one(
    fixture_episodes: RecordedEpisodes, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    native = fixture_episodes.raw_dirs[0]
    root, data = tmp_path / "upstream", tmp_path / "data"
    source = make_upstream_episode(native, root, "pour_tea", 0)
    before = _files(source)
    (result,) = import_directory(sessions, root, data, "imported", "lab-rig")
    assert result.outcome == "imported", result.reason
    raw = data / "raw" / "pour_tea" / "0000"
    converted = convert_episode(raw, tmp_path / "out")
    report = validate_episode(raw, tmp_path / "out", ValidationThresholds())
    assert report.passed, report.summary()
    assert report.result("raw_manifest").passed and report.result("container_integrity").passed
    assert _files(source) == before
    # Against the same recording converted natively: as many frames, but for one at each end
    # (upstream's rule picks another reference camera, here left_wrist for our scene: its frames
    # are out of phase with the scene's, so the common window, the same length both ways, can
    # hold one more of its frames at each end) and the frames a camera lost. The joints are
    # upstream's robot data (host time) on the grid, which is host time too.
    mine = convert_episode(native, tmp_path / "native")
    lost = sum(json.loads((native / "metadata.json").read_text())["grab_errors"].values())
    assert abs(converted.frames - mine.frames) <= 2 + lost
    with (
        np.load(tmp_path / "out" / "lowdim.npz") as lowdim,
        np.load(source / "robot_data.npz") as robot,
    ):
        grid, times = lowdim["timestamps"], robot["timestamps"]
        for block, side in enumerate("lr"):
            truth = robot[f"follower_{side}_joint_pos_7d"].astype(np.float64)
            for column in range(7):
                expected = np.interp(grid - times[0], times - times[0], truth[:, column])
                got = lowdim["joints"][:, block * 7 + column]
                assert np.max(np.abs(got - expected)) < 1e-6
    assert converted.metadata["teacher"] == "imported"
    # A changed file is now refused by the integrity check, naming the file.
    (source / "robot_data.npz").write_bytes(b"x" * (source / "robot_data.npz").stat().st_size)
    report = validate_episode(raw, tmp_path / "out", ValidationThresholds())
    assert "robot_data.npz: sha256 differs" in report.result("raw_manifest").message


def test_a_collision_with_a_native_episode_is_one_named_error(
    fixture_episodes: RecordedEpisodes, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    from tests.fixtures.processing_episodes import register_copies

    data = tmp_path / "data"
    register_copies(fixture_episodes, data, sessions)
    source = make_upstream_episode(fixture_episodes.raw_dirs[0], tmp_path / "up", "pick_cube", 0)
    with pytest.raises(EpisodeIndexTakenError, match="pick_cube/0000 is already taken"):
        import_episode(sessions, source, data, "imported", "lab-rig")
    # The same for our own: registering a directory whose index a live episode holds.
    copy = tmp_path / "copy" / "raw" / "pick_cube" / "0000"
    shutil.copytree(fixture_episodes.raw_dirs[1], copy)
    meta = json.loads((copy / "metadata.json").read_text())
    with session_scope(sessions) as session, pytest.raises(EpisodeIndexTakenError):
        meta_index = meta["episode_index"]
        registration.ensure_index_free(session, "pick_cube", meta_index, f"pick_cube/{meta_index}")


def test_import_and_convert_through_the_cli(
    fixture_episodes: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(tmp_path / "data"))
    runner = CliRunner()
    assert runner.invoke(app, ["db", "upgrade"]).exit_code == 0
    for i, native in enumerate(fixture_episodes.raw_dirs[:2]):
        make_upstream_episode(native, tmp_path / "up", "pour_tea", i)
    _tiny_upstream_episode(tmp_path / "up", "tidy_up", 0, step_clock=True)
    db_dir = write_upstream_db(tmp_path / "db", [
        {"task": "pour_tea", "index": i, "status": "success", "teacher": "Grace Hopper"}
        for i in range(2)])  # fmt: skip
    result = runner.invoke(app, ["register", "--import", str(tmp_path / "up"),
                                 "--upstream-db", str(db_dir), "--teacher", "Ada Lovelace",
                                 "--reference-camera", "scene"])  # fmt: skip
    # tidy_up/0 cannot convert: registered as failed, the others imported, exit 1 in a line.
    assert result.exit_code == 1, result.output
    assert "pour_tea/0001" in result.stdout and "RealSense" in result.stdout
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("error: 1 of 3 episodes registered as failed") and "tidy_up/0000" in line
    by_task = runner.invoke(app, ["convert", "--task", "pour_tea"])
    assert by_task.exit_code == 0, by_task.output
    assert "2 of 2 episodes converted and valid" in by_task.stdout
    bars = re.findall(r"pour_tea/000\d\b.*?(\d+)/(\d+)", by_task.stderr)
    assert len(bars) == 2 and all(done == total and int(total) > 30 for done, total in bars)
    one = runner.invoke(app, ["convert", "pour_tea/1"])
    assert one.exit_code == 0 and "up to date" in one.stdout
    every = runner.invoke(app, ["convert", "--all"])  # the refused one fails, in one line
    assert every.exit_code == 1 and "2 of 3 episodes valid (0 converted, 2 already" in every.stdout
    assert "Traceback" not in every.output
    status = json.loads(runner.invoke(app, ["status", "--json", "--all"]).stdout)
    rows = {(e["task"], e["episode_index"]): e for e in status["episodes"]}
    assert set(rows) == {("pour_tea", 0), ("pour_tea", 1), ("tidy_up", 0)}
    assert rows[("pour_tea", 1)]["verdict"] == "success"
    assert rows[("pour_tea", 1)]["teacher"] == "Grace Hopper"
    assert rows[("tidy_up", 0)]["teacher"] == "Ada Lovelace"  # not in upstream's database
    assert rows[("tidy_up", 0)]["processing_state"] == "failed"
    missing = runner.invoke(app, ["register", "--import", str(tmp_path / "nope")])
    assert missing.exit_code == 2 and "not a directory" in missing.stderr
    other = tmp_path / "other"
    make_upstream_episode(fixture_episodes.raw_dirs[2], other, "pour_tea", 0)
    taken = runner.invoke(app, ["register", "--import", str(other)])
    assert taken.exit_code == 2 and "pour_tea/0000 is already taken" in taken.stderr
    assert len(taken.stderr.strip().splitlines()) == 1


def test_registered_recording_states_of_imports(sessions: sessionmaker[Session],
                                                tmp_path: Path) -> None:  # fmt: skip
    directory = _tiny_upstream_episode(tmp_path / "up", "tidy_up", 0)
    meta = json.loads((directory / "metadata.json").read_text())
    (directory / "metadata.json").write_text(json.dumps({**meta, "complete": False}))
    (result,) = import_directory(sessions, tmp_path / "up", tmp_path / "data", "imported", "r")
    assert "incomplete" in result.warnings[0]
    with session_scope(sessions) as session:
        row = session.get(Episode, result.episode_id)
        assert row is not None and row.recording_state is RecordingState.INCOMPLETE


def test_upstream_episodes_copied_into_the_data_dir_are_imported_in_place(
    fixture_episodes: RecordedEpisodes, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    from raiden_platform.recording.recovery import find_incomplete

    data = tmp_path / "data"
    source = make_upstream_episode(fixture_episodes.raw_dirs[0], data / "raw", "pour_tea", 0)
    # Before the import it has no manifest, yet recovery does not take it for a crash of ours.
    assert find_incomplete(data) == []
    before = _files(source)
    (result,) = import_directory(sessions, data / "raw", data, "imported", "lab-rig")
    assert result.outcome == "imported", result.reason
    after = _files(source)
    assert {p.name for p in set(after) - set(before)} == {"upstream.json", "manifest.json"}
    assert all(after[p] == content for p, content in before.items())  # theirs: unchanged
    assert json.loads((source / "upstream.json").read_text())["source_dir"] == "."
    assert find_incomplete(data) == []
    assert registration.unregistered_episodes(sessions, data) == []
    convert_episode(source, tmp_path / "out")
    report = validate_episode(source, tmp_path / "out", ValidationThresholds())
    assert report.passed, report.summary()
    again = import_directory(sessions, data / "raw", data, "imported", "lab-rig")
    assert [i.outcome for i in again] == ["already"]


def test_convert_progress_counts_an_imported_episodes_frames(
    fixture_episodes: RecordedEpisodes, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    """Upstream metadata counts no frames: the bar's total comes from the recordings (it was
    1, so the bar read 1/1 while hundreds of frames were converted)."""
    from raiden_platform.cli.convert_command import _expected_frames
    from raiden_platform.conversion.readers.realsense_reader import count_container_frames

    native = fixture_episodes.raw_dirs[0]
    make_upstream_episode(native, tmp_path / "up", "pour_tea", 0)
    (result,) = import_directory(sessions, tmp_path / "up", tmp_path / "data", "imported", "r")
    assert result.outcome == "imported", result.reason
    frames = sum(count_container_frames(p)["color"] for p in (native / "cameras").iterdir())
    assert frames > 3 * 10
    assert _expected_frames(tmp_path / "data" / "raw" / "pour_tea" / "0000") == frames
    recorded = json.loads((native / "metadata.json").read_text())["camera_frames"]
    assert _expected_frames(native) == sum(recorded.values())


def test_an_imported_episode_uses_upstreams_calibration_file(
    fixture_episodes: RecordedEpisodes, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    """Upstream copies calibration_results.json into each raw episode (§7.4); its
    right_base_to_left_base holds left -> right (the trap), and its wrist cameras find their
    arm by name."""
    root, data = tmp_path / "upstream", tmp_path / "data"
    source = make_upstream_episode(fixture_episodes.raw_dirs[0], root, "pour_tea", 0)
    upstream = calibration_json(known_calibration())
    stored = np.array(upstream["bimanual_transform"]["right_base_to_left_base"])
    assert np.allclose(stored, np.linalg.inv(LEFT_FROM_RIGHT))  # as upstream writes it
    for camera in upstream["cameras"].values():
        camera.pop("arm", None)  # upstream's own keys only
    (source / "calibration_results.json").write_text(json.dumps(upstream))
    (result,) = import_directory(sessions, root, data, "imported", "lab-rig")
    assert result.outcome == "imported", result.reason
    out = tmp_path / "out"
    convert_episode(data / "raw" / "pour_tea" / "0000", out)
    with np.load(out / "lowdim.npz") as lowdim:
        assert np.allclose(lowdim["T_left_from_right"], LEFT_FROM_RIGHT)
        left = lowdim["ee_pose_left"]
    cameras = {c["name"]: c for c in json.loads((out / "cameras.json").read_text())["cameras"]}
    assert cameras["left_wrist"]["extrinsics"]["calibrated"]
    assert cameras["scene"]["extrinsics"]["T_base_from_camera"] == SCENE.tolist()
    wrist = np.load(out / "extrinsics" / "left_wrist.npy")
    # At each frame's own time, not the grid's: within a few mm of the grid-time pose.
    assert np.max(np.abs(wrist[:, :3, 3] - (left @ HAND_EYE)[:, :3, 3])) < 0.01
