from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from raiden_platform.clocks import fit_clock, host_clock, to_reference
from raiden_platform.conversion.align import align, robot_problems
from raiden_platform.conversion.readers.realsense_reader import read_realsense_frames
from raiden_platform.conversion.sync import MissingPolicy, sync_cameras
from raiden_platform.devices.sim.camera import SimCamera
from raiden_platform.devices.timecode import read_timecode

T0 = 1_797_000_000_000_000_000
PERIOD = 33_333_333


@given(offset_ms=st.floats(-5000, 5000), drift_ppm=st.floats(-200, 200))
def test_fit_recovers_offset_and_drift(offset_ms: float, drift_ppm: float) -> None:
    host = T0 + np.arange(0, 20_000_000_000, 1_000_000_000, dtype=np.int64)
    camera = (
        host + round(offset_ms * 1e6) + np.rint((host - T0) * drift_ppm * 1e-6).astype(np.int64)
    )
    fit = fit_clock(list(zip(host.tolist(), camera.tolist(), strict=True)))
    assert fit.drift_ppm == pytest.approx(drift_ppm, abs=0.01)
    assert fit.offset_ns == pytest.approx(offset_ms * 1e6, abs=2)
    probe = host[:5] + 123_456
    assert np.all(np.abs(fit.to_host(fit.from_host(probe)) - probe) <= 1)


def test_single_sample_gives_offset_only_and_zed_is_host() -> None:
    fit = fit_clock([(T0, T0 + 5_000)])
    assert (fit.offset_ns, fit.drift_ppm) == (5_000.0, 0.0)
    assert host_clock().to_host(np.array([T0]))[0] == T0
    source, reference = fit_clock([(T0, T0 + 1_000)]), fit_clock([(T0, T0 + 3_000)])
    assert to_reference(np.array([T0 + 1_000]), source, reference)[0] == T0 + 3_000


def _frames(n: int, start: int = T0, period: int = PERIOD) -> np.ndarray:
    return start + np.arange(n, dtype=np.int64) * period


def test_sync_nearest_frames_window_and_drops() -> None:
    scene = _frames(30)
    wrist = _frames(30, start=T0 + 5_000_000)  # 5 ms later
    wrist = np.delete(wrist, [10])  # one lost frame
    result = sync_cameras({"scene": scene, "wrist": wrist}, "scene", PERIOD)
    assert result.trimmed_slots == 1  # scene's first frame is before the wrist's first
    # Without wrist frame 10 its neighbours are 28 and 38 ms away: missing, so dropped.
    assert result.dropped_slots == 1 and result.cameras["wrist"].missing == 1
    assert len(result.grid_ns) == 28
    assert result.cameras["wrist"].max_error_ns == 5_000_000
    assert result.cameras["scene"].max_error_ns == 0


def test_a_lost_frame_is_missing_then_dropped_or_flagged() -> None:
    scene = _frames(30)
    wrist = np.delete(_frames(30, start=T0 + 1_000_000), [10, 11, 12])
    dropped = sync_cameras({"scene": scene, "wrist": wrist}, "scene", PERIOD)
    assert dropped.cameras["wrist"].missing >= 1 and dropped.dropped_slots >= 1
    assert len(dropped.grid_ns) == 30 - dropped.dropped_slots - dropped.trimmed_slots
    flagged = sync_cameras({"scene": scene, "wrist": wrist}, "scene", PERIOD,
                           policy=MissingPolicy.FLAG)  # fmt: skip
    assert flagged.dropped_slots == 0 and (flagged.frame_index["wrist"] == -1).sum() >= 1


def test_duplicates_are_counted() -> None:
    scene = _frames(20)
    slow = T0 + np.arange(10, dtype=np.int64) * 2 * PERIOD  # 15 fps camera
    result = sync_cameras({"scene": scene, "slow": slow}, "scene", 2 * PERIOD,
                          policy=MissingPolicy.FLAG)  # fmt: skip
    assert result.cameras["slow"].duplicates > 0


def test_robot_window_trims_and_never_extrapolates() -> None:
    scene = _frames(30)
    result = sync_cameras({"scene": scene}, "scene", PERIOD,
                          robot_window_ns=(int(scene[5]), int(scene[20])))  # fmt: skip
    assert result.grid_ns[0] == scene[5] and result.grid_ns[-1] == scene[20]
    robot = {"timestamps": np.arange(scene[5], scene[20] + 1, 10_000_000, dtype=np.int64)}
    robot["timestamps"] = robot["timestamps"][robot["timestamps"] <= scene[20]]
    with pytest.raises(ValueError, match="never extrapolated"):
        align({**robot, "a_joint_pos": np.zeros((len(robot["timestamps"]), 6))}, scene)


@settings(max_examples=25)
@given(slope=st.floats(-5, 5), intercept=st.floats(-3, 3))
def test_linear_joints_interpolate_exactly_and_commands_hold(
    slope: float, intercept: float
) -> None:
    t = T0 + np.arange(0, 2_000_000_000, 10_000_000, dtype=np.int64)
    seconds = (t - T0) / 1e9
    robot = {
        "timestamps": t,
        "follower_left_joint_pos": np.stack([intercept + slope * seconds] * 6, axis=1),
        "follower_left_joint_cmd": np.repeat(np.arange(len(t))[:, None], 7, axis=1),
    }
    grid = T0 + np.arange(100_000_000, 1_900_000_000, PERIOD, dtype=np.int64)
    out = align(robot, grid)
    expected = intercept + slope * (grid - T0) / 1e9
    assert np.allclose(out["follower_left_joint_pos"][:, 3], expected, atol=1e-9)
    held = np.searchsorted(t, grid, side="right") - 1
    assert np.array_equal(out["follower_left_joint_cmd"][:, 0], held)


def test_robot_timestamp_checks() -> None:
    t = T0 + np.arange(0, 1_000_000_000, 10_000_000, dtype=np.int64)
    window = (int(t[0]), int(t[-1]))
    assert robot_problems(t, window) == []
    gap = np.concatenate([t[:40], t[46:]])  # 60 ms gap
    assert "ms gap" in robot_problems(gap, window)[0]
    back = t.copy()
    back[30] = back[28]
    assert "do not increase" in robot_problems(back, window)[0]


def test_sim_cameras_sync_to_their_true_capture_times(tmp_path: Path) -> None:
    """Two simulated cameras with different clock offsets and drifts record at once; after the
    clock fits, each frame's timestamp maps to host time within the simulated jitter of the
    true capture time drawn into the frame, and the two cameras sync to a fraction of a
    frame."""
    cameras = {
        "scene": SimCamera("scene", width=160, height=120, serial="sync-1",
                           clock_offset_ns=1_250_000_000, clock_drift_ppm=40.0,
                           timestamp_jitter_ns=200_000, seed=1),
        "wrist": SimCamera("wrist", width=160, height=120, serial="sync-2",
                           clock_offset_ns=-830_000_000, clock_drift_ppm=-25.0,
                           timestamp_jitter_ns=200_000, seed=2),
    }  # fmt: skip
    for camera in cameras.values():
        camera.open()
    try:
        for name, camera in cameras.items():
            camera.start_recording(tmp_path / f"{name}.db3")
        time.sleep(2.5)
        summaries = {name: camera.stop_recording() for name, camera in cameras.items()}
    finally:
        for camera in cameras.values():
            camera.close()
    stamps: dict[str, np.ndarray] = {}
    for name, summary in summaries.items():
        fit = fit_clock([(s.host_ns, s.camera_ns) for s in summary.clock_samples])
        assert fit.drift_ppm == pytest.approx(40.0 if name == "scene" else -25.0, abs=5)
        colour = [f for f in read_realsense_frames(summary.path) if f.stream == "color"]
        camera_ns = np.array([round(f.timestamp_ms * 1e6) for f in colour], dtype=np.int64)
        truth = np.array([read_timecode(f.data) for f in colour], dtype=np.int64)
        mapped = fit.to_host(camera_ns)
        assert np.max(np.abs(mapped - truth)) < 1_500_000  # 1.5 ms: jitter + fit error
        stamps[name] = mapped
    result = sync_cameras(stamps, "scene", PERIOD)
    assert len(result.grid_ns) > 50
    assert result.cameras["wrist"].max_error_ns <= PERIOD // 2
