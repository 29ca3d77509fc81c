"""End to end on the simulated rig: record, commit, register (SQLite and PostgreSQL)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import episode as layout
from raiden_platform.db import episodes as db_episodes
from raiden_platform.db import status
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import EpisodeFile
from raiden_platform.db.states import RecordingState, Verdict
from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.sim.motors import MotorFaults
from raiden_platform.errors import CameraError, ConfigError, DeviceError
from raiden_platform.kinematics.calibration import write_calibration
from raiden_platform.pacing import host_steal_s
from raiden_platform.recording import registration
from raiden_platform.recording.controls import OperatorControls, ScriptedControls
from raiden_platform.recording.episode_writer import verify_manifest
from raiden_platform.recording.recovery import find_incomplete
from raiden_platform.recording.session import RecordingSession, load_calibration, next_free_index
from raiden_platform.rig_devices import RigDevices, open_rig
from tests.fixtures.calibration_files import known_calibration
from tests.fixtures.rows import seed_catalog
from tests.fixtures.sim_rig_config import small_sim_rig


@pytest.fixture
def catalog_sessions(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    with session_scope(sessions) as session:
        seed_catalog(session)
    return sessions


def test_two_episodes_are_committed_and_registered(
    catalog_sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    data_dir = tmp_path / "data"
    config = small_sim_rig()
    follower = config.pairs()[0].follower.name
    prefix = layout.robot_key_prefix("follower", config.pairs()[0].side.value)  # follower_l
    with open_rig(config) as devices:
        session = RecordingSession(devices, data_dir, catalog_sessions, task="pick_cube",
                                   instruction="do pick_cube", teacher="ada")  # fmt: skip
        outcomes = session.run(ScriptedControls(2, 1.0, Verdict.SUCCESS))
        commanded_at_close = devices.arms[follower].commanded()
    assert [o.index for o in outcomes] == [0, 1]
    for outcome in outcomes:
        assert outcome.complete and outcome.registered
        assert verify_manifest(outcome.directory) == []
        assert 90 <= outcome.robot_samples <= 110  # 1 s at 100 Hz
        assert 25 <= outcome.camera_frames["scene"] <= 35
        with np.load(outcome.directory / "robot_data.npz", allow_pickle=False) as data:
            stamps = data["timestamps"]
            assert len(stamps) == outcome.robot_samples
            assert np.all(np.diff(stamps) > 0)
            assert data[f"{prefix}_joint_cmd"].shape == (len(stamps), 7)
        loop = json.loads((outcome.directory / "metadata.json").read_text())["robot_loop"]
        assert loop["samples"] == outcome.robot_samples and loop["missed_deadlines"] >= 0
        if host_steal_s() is not None:  # Linux reports it: the episode's share is recorded
            assert 0 <= loop["host_steal_s"] < 5
    # The session ended by taking the follower home before its motors went off.
    assert np.allclose(commanded_at_close, [0, 0, 0, 0, 0, 0, 1.0])
    with session_scope(catalog_sessions) as db:
        rows = status.list_status(db, limit=None)
        assert {r.episode_id for r in rows} == {o.episode_id for o in outcomes}
        assert all(r.verdict == "success" and r.recording_state == "recorded" for r in rows)
        files = db.query(EpisodeFile).filter_by(episode_id=outcomes[0].episode_id).all()
        assert {f.relative_path for f in files} >= {"cameras/scene.db3", "robot_data.npz"}


def test_a_motor_fault_mid_episode_keeps_it_as_incomplete(
    catalog_sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    data_dir = tmp_path / "data"
    config = small_sim_rig()
    with open_rig(config) as devices:
        session = RecordingSession(devices, data_dir, catalog_sessions, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        assert devices.simulator is not None
        leader = config.pairs()[0].leader.name

        class FaultingControls(ScriptedControls):
            def wait_stop(self, abort):  # type: ignore[no-untyped-def]
                abort.wait(0.5)
                devices.simulator.buses[leader].motors[2].faults.status = (  # type: ignore[union-attr]
                    dm.MotorStatus.OVER_CURRENT
                )
                abort.wait(3.0)

        outcomes = session.run(FaultingControls(3, 1.0, Verdict.SUCCESS))
        (follower,) = devices.followers()
        assert follower.error is None  # the leader faulted; its follower was taken home
        assert np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])
    assert len(outcomes) == 1 and not outcomes[0].complete
    assert "over current" in outcomes[0].stop_reason
    assert session.failure is not None
    assert outcomes[0].directory.parent == data_dir / "quarantine" / "pick_cube"
    assert verify_manifest(outcomes[0].directory) == []
    assert next_free_index(data_dir, "pick_cube") == 0  # the index is free for the retake
    kept = json.loads((outcomes[0].directory / "metadata.json").read_text())
    assert kept["robot_frames"] > 30 and kept["duration_s"] > 0.3  # what was recorded stays
    with session_scope(catalog_sessions) as db:
        row = db_episodes.resolve_episode(db, str(outcomes[0].episode_id))
        assert row.recording_state is RecordingState.INCOMPLETE
        assert row.robot_frame_count == kept["robot_frames"]


def test_a_camera_that_fails_to_start_ends_the_episode_as_incomplete(
    catalog_sessions: sessionmaker[Session], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with open_rig(small_sim_rig(cameras=2)) as devices:
        broken = devices.cameras["left_wrist"]

        def refuse(path: Path) -> None:
            raise CameraError("camera 'left_wrist': USB link lost", device="left_wrist")

        monkeypatch.setattr(broken, "start_recording", refuse)
        session = RecordingSession(devices, tmp_path / "data", catalog_sessions,
                                   task="pick_cube", instruction="", teacher="ada")  # fmt: skip
        outcomes = session.run(ScriptedControls(2, 1.0))
    assert len(outcomes) == 1 and not outcomes[0].complete
    assert "USB link lost" in outcomes[0].stop_reason
    # The camera that did start was stopped and its file kept with the episode.
    assert (outcomes[0].directory / "cameras" / "scene.db3").exists()
    assert verify_manifest(outcomes[0].directory) == []


def test_the_calibration_is_snapshotted_into_each_episode(
    catalog_sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    calibration = tmp_path / "calibration.json"
    write_calibration(calibration, known_calibration())
    config = small_sim_rig().model_copy(update={"calibration_file": calibration})
    with open_rig(config) as devices:
        session = RecordingSession(devices, tmp_path / "data", catalog_sessions,
                                   task="pick_cube", instruction="", teacher="ada")  # fmt: skip
        outcomes = session.run(ScriptedControls(2, 0.3))
    for outcome in outcomes:
        assert (outcome.directory / "calibration_results.json").exists()
    with session_scope(catalog_sessions) as db:
        rows = [db_episodes.resolve_episode(db, str(o.episode_id)) for o in outcomes]
        assert rows[0].calibration_id is not None
        assert rows[0].calibration_id == rows[1].calibration_id  # stored once


def test_a_calibration_file_that_is_not_one_stops_before_recording(tmp_path: Path) -> None:
    calibration = tmp_path / "calibration.json"
    calibration.write_text('{"scene": {"T_base_camera": [[1, 0, 0, 0.5]]}, "method": "test"}')
    with pytest.raises(ConfigError, match=rf"^calibration file {calibration}: version: missing$"):
        load_calibration(calibration)
    write_calibration(calibration, known_calibration())
    assert load_calibration(calibration) == json.loads(calibration.read_text())


def test_a_calibration_file_without_one_of_the_rigs_cameras_stops_before_recording(
    catalog_sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    """A file that does not know a camera (renamed or added since it was calibrated) is stale:
    its episodes would say that camera is uncalibrated only once converted."""
    calibration = tmp_path / "calibration.json"
    write_calibration(calibration, known_calibration())
    before = calibration.read_bytes()
    config = small_sim_rig(cameras=2).model_copy(update={"calibration_file": calibration})
    renamed = config.cameras[1].model_copy(update={"name": "wrist_cam"})
    config = config.model_copy(update={"cameras": (config.cameras[0], renamed)})
    missing = rf"^calibration file {calibration}: cameras\.wrist_cam: missing"
    with (
        open_rig(config, arms=False, cameras=False) as devices,
        pytest.raises(ConfigError, match=missing),
    ):
        RecordingSession(devices, tmp_path / "data", catalog_sessions, task="pick_cube",
                         instruction="", teacher="ada")  # fmt: skip
    assert calibration.read_bytes() == before
    assert not (tmp_path / "data").exists()


def test_without_a_database_episodes_are_saved_for_later(tmp_path: Path) -> None:
    with open_rig(small_sim_rig()) as devices:
        session = RecordingSession(devices, tmp_path / "data", None, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        (outcome,) = session.run(ScriptedControls(1, 0.5))
    assert outcome.complete and not outcome.registered
    assert verify_manifest(outcome.directory) == []


def test_episodes_saved_while_the_db_was_away_are_registered_later(
    catalog_sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    data_dir = tmp_path / "data"
    config = small_sim_rig()
    with open_rig(config) as devices:
        session = RecordingSession(devices, data_dir, None, task="pick_cube", instruction="",
                                   teacher="ada")  # fmt: skip
        (good,) = session.run(ScriptedControls(1, 0.4))
        leader = config.pairs()[0].leader.name
        assert devices.simulator is not None
        faulty = RecordingSession(devices, data_dir, None, task="pick_cube", instruction="",
                                  teacher="ada")  # fmt: skip

        class Faulting(ScriptedControls):
            def wait_stop(self, abort):  # type: ignore[no-untyped-def]
                abort.wait(0.3)
                devices.simulator.buses[leader].motors[1].faults.status = (  # type: ignore[union-attr]
                    dm.MotorStatus.OVERLOAD
                )
                abort.wait(3.0)

        (bad,) = faulty.run(Faulting(1, 1.0))
    assert good.complete and not bad.complete and not good.registered
    found = registration.unregistered_episodes(catalog_sessions, data_dir)
    assert {(d, s) for d, s in found} == {
        (good.directory, RecordingState.RECORDED),
        (bad.directory, RecordingState.INCOMPLETE),
    }
    for directory, state in found:
        registration.register_found(catalog_sessions, data_dir, directory, state)
    assert registration.unregistered_episodes(catalog_sessions, data_dir) == []
    with session_scope(catalog_sessions) as db:
        row = db_episodes.resolve_episode(db, str(bad.episode_id))
        assert row.recording_state is RecordingState.INCOMPLETE
        assert row.raw_path.startswith("quarantine/")


def test_a_full_disk_stops_the_episode_cleanly_as_incomplete(
    catalog_sessions: sessionmaker[Session], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from raiden_platform.recording import joint_stream

    real_write = joint_stream.write_with
    calls = {"n": 0}

    def filling_disk(path: Path, write):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] > 2:  # the first second fits, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real_write(path, write)

    monkeypatch.setattr(joint_stream, "write_with", filling_disk)
    with open_rig(small_sim_rig()) as devices:
        session = RecordingSession(devices, tmp_path / "data", catalog_sessions,
                                   task="pick_cube", instruction="", teacher="ada")  # fmt: skip
        outcomes = session.run(ScriptedControls(3, 3.0))
    assert len(outcomes) == 1 and not outcomes[0].complete
    assert "No space left on device" in outcomes[0].stop_reason
    assert session.failure is not None
    kept = json.loads((outcomes[0].directory / "metadata.json").read_text())
    assert kept["complete"] is False and kept["robot_frames"] >= 50  # the chunks that fit


def _buttons_that_fault(devices: RigDevices, fault: Callable[[MotorFaults], None],
                        fault_at: list[float]) -> Callable[[], tuple[bool, bool]]:  # fmt: skip
    """`devices.handle_buttons`, but once `fault_at` holds a time that has passed, the first
    read makes the leader's motor 3 misbehave and reads only after the leader has stopped on
    it. That pins the interleaving where the button read meets the fault before the teleop
    thread has stopped the episode (the teleop thread, at twice the rate, usually wins)."""
    (pair,) = devices.config.pairs()
    leader = devices.arms[pair.leader.name]
    assert devices.simulator is not None
    motor = devices.simulator.buses[leader.name].motors[3]

    def read() -> tuple[bool, bool]:
        if fault_at and time.monotonic() >= fault_at[0] and leader.error is None:
            fault(motor.faults)
            deadline = time.monotonic() + 5.0
            while leader.error is None and time.monotonic() < deadline:
                time.sleep(0.001)
        return devices.handle_buttons()

    return read


def _over_current(faults: MotorFaults) -> None:
    faults.status = dm.MotorStatus.OVER_CURRENT


def _no_reply(faults: MotorFaults) -> None:
    faults.no_reply = True


@pytest.mark.parametrize(("fault", "described"), [(_over_current, "(over current)"),
                                                   (_no_reply, "did not answer")])  # fmt: skip
def test_a_leader_fault_met_by_the_button_read_ends_the_episode_as_incomplete(
    catalog_sessions: sessionmaker[Session], tmp_path: Path,
    fault: Callable[[MotorFaults], None], described: str,
) -> None:  # fmt: skip
    """The operator's controls read the handle buttons of a leader that has just faulted:
    the episode stops at once as incomplete, saved and registered, like any other fault."""
    data_dir = tmp_path / "data"
    config = small_sim_rig()
    leader = config.pairs()[0].leader
    with open_rig(config) as devices:
        assert devices.simulator is not None
        simulator = devices.simulator
        fault_at: list[float] = []

        def prompt(message: str) -> None:
            if message.startswith("ready"):  # the simulated person starts an episode
                threading.Timer(0.2, simulator.press, ("top", 0.2)).start()
            elif message.startswith("recording"):
                fault_at.append(time.monotonic() + 1.0)

        controls = OperatorControls(_buttons_that_fault(devices, fault, fault_at), None,
                                    verdict_timeout_s=60.0, on_prompt=prompt)  # fmt: skip
        session = RecordingSession(devices, data_dir, catalog_sessions, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        # A regression could leave the episode running: end it, so the test fails, not hangs.
        watchdog = threading.Timer(20.0, session._fail, (TimeoutError("still recording"),))
        watchdog.daemon = True
        watchdog.start()
        began = time.monotonic()
        outcomes = session.run(controls)
        watchdog.cancel()
        (follower,) = devices.followers()
        assert follower.error is None  # the healthy follower was taken home
        assert np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])
    assert time.monotonic() - began < 10.0
    (outcome,) = outcomes
    assert not outcome.complete and outcome.verdict is Verdict.PENDING
    assert outcome.stop_reason.startswith(f"fault: arm {leader.name} stopped: motor 3 on bus")
    assert leader.channel in outcome.stop_reason and described in outcome.stop_reason
    assert isinstance(session.failure, DeviceError)
    # Saved on the spot, not left for `raiden recover`: quarantined with its joint chunks
    # consolidated, the camera stopped and kept, and registered as incomplete.
    assert outcome.directory.parent == data_dir / "quarantine" / "pick_cube"
    assert find_incomplete(data_dir) == []
    assert verify_manifest(outcome.directory) == []
    kept = json.loads((outcome.directory / "metadata.json").read_text())
    assert kept["complete"] is False and kept["robot_frames"] > 50  # the second before it
    with np.load(outcome.directory / "robot_data.npz", allow_pickle=False) as data:
        assert len(data["timestamps"]) == kept["robot_frames"]
    assert (outcome.directory / "cameras" / "scene.db3").exists()
    assert outcome.camera_frames["scene"] > 10
    with session_scope(catalog_sessions) as db:
        row = db_episodes.resolve_episode(db, str(outcome.episode_id))
        assert row.recording_state is RecordingState.INCOMPLETE


def test_a_leader_fault_met_by_the_button_read_while_ready_ends_the_session(
    tmp_path: Path,
) -> None:
    """Between episodes nothing is being recorded: the session ends with the fault as its
    reason and the follower goes home, as after a teleop fault."""
    with open_rig(small_sim_rig()) as devices:
        controls = OperatorControls(_buttons_that_fault(devices, _over_current, [0.0]), None)
        session = RecordingSession(devices, tmp_path / "data", None, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        assert session.run(controls) == []
        (follower,) = devices.followers()
        assert follower.error is None
        assert np.allclose(follower.commanded(), [0, 0, 0, 0, 0, 0, 1.0])
    assert isinstance(session.failure, DeviceError)
    assert "(over current)" in str(session.failure)
    assert not (tmp_path / "data" / "raw").exists()
