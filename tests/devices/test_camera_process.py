from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.conversion.readers.realsense_reader import (
    count_container_frames,
    read_realsense_frames,
)
from raiden_platform.devices.camera_process import CameraProcess
from raiden_platform.devices.config import SimCameraConfig
from raiden_platform.devices.sim.follower_states import FollowerStates
from raiden_platform.errors import CameraError


def _config(**overrides: object) -> SimCameraConfig:
    values: dict[str, object] = {
        "name": "scene",
        "role": "scene",
        "serial": "sim-proc-1",
        "width": 160,
        "height": 120,
        "clock_offset_ms": 500.0,
    }
    values.update(overrides)
    return SimCameraConfig(**values)  # type: ignore[arg-type]


def _hold(states: FollowerStates, joints: float, at_ns: int) -> None:
    for ring in range(14):
        states.record(ring, at_ns, joints)


def test_records_in_a_child_process_and_reads_its_clock(tmp_path: Path) -> None:
    states = FollowerStates.create()
    _hold(states, 0.3, time.time_ns())
    camera = CameraProcess(_config(scene="planar"), follower_states=states.name)
    with camera:
        assert camera.recording_extension == ".db3"
        assert camera.intrinsics().width == 160
        # The clock is the camera's (500 ms offset at open), read locally from host time.
        first = camera.timestamp_ns()
        time.sleep(0.2)
        assert 0.15e9 < camera.timestamp_ns() - first < 0.3e9
        assert 0.4e9 < first < 10e9
        path = tmp_path / "scene.db3"
        camera.start_recording(path)
        time.sleep(0.5)
        now_ns = time.time_ns()  # the arms jump: frames captured from now on show the new pose
        _hold(states, 0.3, now_ns)
        _hold(states, 1.2, now_ns + 1)
        time.sleep(0.5)
        summary = camera.stop_recording()
        with pytest.raises(CameraError, match="own process"):
            camera.grab()
    states.close()
    assert 25 <= summary.frames <= 35 and summary.grab_errors == 0
    assert len(summary.clock_samples) >= 2
    assert path.exists() and count_container_frames(path)["color"] == summary.frames
    # Below the timecode (the top 4 rows of 8x8 blocks) a frame is the arms alone.
    color = [f.data[32:] for f in read_realsense_frames(path) if f.stream == "color"]
    assert np.array_equal(color[0], color[1]), "one pose, one picture"
    assert not np.array_equal(color[0], color[-1]), "the shared follower states moved the arms"


def test_a_failing_camera_reports_in_the_parent(tmp_path: Path) -> None:
    with CameraProcess(_config()) as camera:
        camera.start_recording(tmp_path / "a.db3")
        with pytest.raises(CameraError, match="scene"):
            camera.start_recording(tmp_path / "b.db3")  # already recording
        camera.stop_recording()


def test_ctrl_c_in_the_process_group_does_not_lose_the_recording(tmp_path: Path) -> None:
    import os
    import signal

    with CameraProcess(_config()) as camera:
        path = tmp_path / "scene.db3"
        camera.start_recording(path)
        time.sleep(0.3)
        os.kill(camera._child.pid, signal.SIGINT)  # type: ignore[arg-type]  # what Ctrl-C sends the whole group
        time.sleep(0.3)
        summary = camera.stop_recording()
    assert summary.frames > 5 and path.exists()


def test_a_camera_that_cannot_be_made_is_one_clear_error() -> None:
    # Past the config's checks (model_copy does not validate): the child's SimCamera refuses it.
    bad = _config().model_copy(update={"width": 8})
    with pytest.raises(CameraError, match="scene"):
        CameraProcess(bad).open()


def test_a_process_that_cannot_start_raises_its_own_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from multiprocessing.context import SpawnProcess

    def refuse(self: SpawnProcess) -> None:
        raise OSError("no more processes")

    monkeypatch.setattr(SpawnProcess, "start", refuse)
    camera = CameraProcess(_config())
    # Not "can only join a started process" from close().
    with pytest.raises(OSError, match="no more processes"):
        camera.open()
    assert camera._child.pid is None
