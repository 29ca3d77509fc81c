"""SimCamera end to end: record with the SDK's recorder, read back with the conversion reader."""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from raiden_platform.conversion.readers.realsense_reader import (
    RealSenseFrame,
    count_container_frames,
    read_realsense_frames,
)
from raiden_platform.conversion.readers.rosbag_frames import read_container_frames
from raiden_platform.devices.camera import CameraFrame, RecordingSummary
from raiden_platform.devices.recording_file import partial_path_for
from raiden_platform.devices.sim.camera import SimCamera
from raiden_platform.devices.timecode import BLOCK_PX, read_timecode
from raiden_platform.errors import CameraError

FPS = 30
PERIOD_NS = 1e9 / FPS


class Arms:
    """A stand-in for the simulated follower arms: the test moves them, the camera reads."""

    def __init__(self) -> None:
        self.joints = np.zeros(14)

    def __call__(self, host_ns: int) -> npt.NDArray[np.float64]:
        return self.joints.copy()


@pytest.fixture
def arms() -> Arms:
    return Arms()


@pytest.fixture
def camera(arms: Arms) -> Iterator[SimCamera]:
    with SimCamera(
        "scene", seed=1, clock_offset_ns=7_000_000_000_000, clock_drift_ppm=150.0,
        timestamp_jitter_ns=200_000, pose_source=arms, queue_size=64,
    ) as cam:  # fmt: skip
        yield cam


def _record(
    camera: SimCamera, path: Path, seconds: float, arms: Arms | None = None
) -> tuple[RecordingSummary, list[CameraFrame]]:
    """Record for `seconds` while grabbing every frame (and moving the arms, if given)."""
    camera.start_recording(path)
    grabbed: list[CameraFrame] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if arms is not None:
            arms.joints[:] = 0.6 * np.sin(3.0 * time.monotonic() + np.arange(14))
        frame = camera.grab(0.5)
        if frame is not None:
            grabbed.append(frame)
    summary = camera.stop_recording()
    while (frame := camera.grab(0.0)) is not None:  # frames taken just before the stop
        grabbed.append(frame)
    return summary, grabbed


def _by_stream(frames: list[RealSenseFrame], stream: str) -> list[RealSenseFrame]:
    return [f for f in frames if f.stream == stream]


def test_recording_reads_back_exactly(camera: SimCamera, arms: Arms, tmp_path: Path) -> None:
    path = tmp_path / "scene.db3"
    summary, grabbed = _record(camera, path, 1.5, arms)
    frames = list(read_realsense_frames(path))
    color, depth = _by_stream(frames, "color"), _by_stream(frames, "depth")

    n = summary.frames
    assert n >= 40
    assert summary.grab_errors == 0
    assert count_container_frames(path) == {"color": n, "depth": n}
    assert [f.frame_number for f in color] == list(range(n))
    assert [f.frame_number for f in depth] == list(range(n))
    assert {f.timestamp_domain for f in frames} == {"hardware_clock"}
    assert {f.depth_units for f in depth} == {0.001}
    assert summary.first_timestamp_ns == round(color[0].timestamp_ms * 1e6)
    assert summary.last_timestamp_ns == round(color[-1].timestamp_ms * 1e6)

    # Every recorded frame is the one the camera handed to grab(): same number, same
    # timestamp, same pixels (the container is lossless); the timecode ties them.
    handed = {read_timecode(f.color): f for f in grabbed}
    for c, d in zip(color, depth, strict=True):
        frame = handed[read_timecode(c.data)]  # type: ignore[arg-type]
        assert c.frame_number == d.frame_number == frame.index
        assert c.timestamp_ms == d.timestamp_ms == frame.timestamp_ns / 1e6
        assert frame.depth is not None
        assert np.array_equal(c.data, frame.color)
        assert np.array_equal(d.data, frame.depth)


def test_timestamps_follow_the_camera_clock(camera: SimCamera, arms: Arms, tmp_path: Path) -> None:
    summary, _ = _record(camera, tmp_path / "scene.db3", 1.5, arms)
    color = _by_stream(list(read_realsense_frames(tmp_path / "scene.db3")), "color")
    host_ns = np.array([read_timecode(f.data) for f in color], dtype=np.int64)  # type: ignore[arg-type]
    camera_ns = np.array([f.timestamp_ms * 1e6 for f in color])

    # The shutter keeps time: frame n is captured n periods after frame 0.
    numbers = np.array([f.frame_number for f in color])
    assert (np.diff(host_ns) > 0).all()
    assert np.abs(host_ns - host_ns[0] - (numbers - numbers[0]) * PERIOD_NS).max() < 1e6

    # The clock samples are exact points of offset + elapsed * (1 + drift); the frames' stamps
    # lie on that line within the jitter (sigma 0.2 ms).
    samples = summary.clock_samples
    assert len(samples) >= 2
    first, last = samples[0], samples[-1]
    rate = (last.camera_ns - first.camera_ns) / (last.host_ns - first.host_ns)
    assert rate == pytest.approx(1 + 150e-6, abs=1e-8)
    assert first.camera_ns - 7_000_000_000_000 < 5e9  # seconds after open, on this clock
    residual_ns = camera_ns - (first.camera_ns + (host_ns - first.host_ns) * rate)
    assert np.abs(residual_ns).max() < 5 * 200_000
    assert 100_000 < residual_ns.std() < 300_000


def test_clock_samples_are_taken_about_once_a_second(camera: SimCamera, tmp_path: Path) -> None:
    before = camera.timestamp_ns()
    summary, _ = _record(camera, tmp_path / "scene.db3", 2.3)
    after = camera.timestamp_ns()
    samples = summary.clock_samples
    assert len(samples) >= 4  # start, ~1 s, ~2 s, stop
    gaps_s = np.diff([s.host_ns for s in samples]) / 1e9
    assert gaps_s[:-1] == pytest.approx(1.0, abs=0.1)
    assert before < samples[0].camera_ns <= samples[-1].camera_ns < after
    assert list(samples) == camera.clock_samples()[-len(samples) :]


def test_scene_follows_the_pose(camera: SimCamera, arms: Arms) -> None:
    def frame_after_pose(joints: npt.NDArray[np.float64]) -> CameraFrame:
        arms.joints[:] = joints
        changed_ns = time.time_ns()
        while True:
            frame = camera.grab(1.0)
            assert frame is not None
            code = read_timecode(frame.color)
            assert code is not None
            if code > changed_ns:
                return frame

    rest = frame_after_pose(np.zeros(14))
    reach = frame_after_pose(np.array([0.8, -0.5, 0.4, 0, 0, 0, 1.0] * 2))
    rest_again = frame_after_pose(np.zeros(14))
    below_code = slice(2 * BLOCK_PX, None)
    assert rest.depth is not None and reach.depth is not None and rest_again.depth is not None
    moved = np.any(rest.color[below_code] != reach.color[below_code], axis=-1)
    assert moved.sum() > 1000
    assert (rest.depth[below_code] != reach.depth[below_code]).sum() > 1000
    # Deterministic: the same pose draws the same picture.
    assert np.array_equal(rest.color[below_code], rest_again.color[below_code])
    assert np.array_equal(rest.depth, rest_again.depth)


def test_dropped_frames_show_as_gaps(arms: Arms, tmp_path: Path) -> None:
    path = tmp_path / "lossy.db3"
    with SimCamera("lossy", seed=5, drop_rate=0.3, pose_source=arms, queue_size=64) as camera:
        summary, _ = _record(camera, path, 1.2)
    numbers = [f.frame_number for f in read_realsense_frames(path) if f.stream == "color"]
    assert len(numbers) == summary.frames == count_container_frames(path)["color"]
    expected = 1.2 * FPS
    assert 0.4 * expected < len(numbers) < 0.9 * expected
    assert numbers == sorted(set(numbers))
    missing = numbers[-1] + 1 - len(numbers)
    assert missing > 0
    assert missing <= summary.grab_errors <= missing + 3  # drops after the last frame count too


class StallingArms(Arms):
    """Arms whose pose source blocks the camera's thread twice: as a busy host would."""

    def __init__(self, stalls_s: dict[int, float]) -> None:
        super().__init__()
        self.calls = 0
        self.stalls_s = stalls_s

    def __call__(self, host_ns: int) -> npt.NDArray[np.float64]:
        self.calls += 1
        time.sleep(self.stalls_s.get(self.calls, 0.0))
        return super().__call__(host_ns)


def test_a_late_host_gets_frames_back_to_back_until_the_buffer_overflows(
    tmp_path: Path,
) -> None:
    arms = StallingArms({8: 0.3, 30: 0.8})  # 9 periods: caught up; 24 periods: 8 lost
    path = tmp_path / "late.db3"
    with SimCamera("late", pose_source=arms, queue_size=64) as camera:
        camera.start_recording(path)
        time.sleep(2.5)
        summary = camera.stop_recording()
    color = [f for f in read_realsense_frames(path) if f.stream == "color"]
    numbers = [f.frame_number for f in color]
    lost = numbers[-1] + 1 - len(numbers)
    # A loaded machine can leave the thread behind at the stop: those frames count too.
    assert 4 <= lost <= 10 and lost <= summary.grab_errors
    first_gap = next(i for i, (a, b) in enumerate(itertools.pairwise(numbers)) if b != a + 1)
    assert first_gap > 25  # the short stall lost nothing
    # Overdue frames keep their capture moments: the timecodes stay on the frame clock.
    host_ns = np.array([read_timecode(f.data) for f in color], dtype=np.int64)  # type: ignore[arg-type]
    offsets_ns = host_ns - host_ns[0] - (np.array(numbers) - numbers[0]) * PERIOD_NS
    assert np.abs(offsets_ns).max() < 1e6


class ArmsThatStallOnce(Arms):
    """Arms whose pose source blocks the camera's thread once, for `stall_s`, when asked."""

    def __init__(self) -> None:
        super().__init__()
        self.stall_s = 0.0
        self.stalled = threading.Event()

    def __call__(self, host_ns: int) -> npt.NDArray[np.float64]:
        stall_s, self.stall_s = self.stall_s, 0.0
        if stall_s:
            self.stalled.set()
            time.sleep(stall_s)
        return super().__call__(host_ns)


def test_frames_a_stalled_thread_still_owes_at_the_stop_are_counted_lost(
    tmp_path: Path,
) -> None:
    """The stop comes while the camera's thread is stalled: the frames captured since were
    never delivered. They used to be counted nowhere, so a take that a stall cut short
    looked whole (CI: a demo take whose cameras and joints overlapped for one frame)."""
    arms = ArmsThatStallOnce()
    path = tmp_path / "cut.db3"
    with SimCamera("cut", pose_source=arms, queue_size=64) as camera:
        camera.start_recording(path)
        time.sleep(0.3)
        arms.stall_s = 1.2
        assert arms.stalled.wait(1.0)
        time.sleep(0.6)
        summary = camera.stop_recording()
    start, stop = summary.clock_samples[0].host_ns, summary.clock_samples[-1].host_ns
    due = (stop - start) / PERIOD_NS
    numbers = [f.frame_number for f in read_realsense_frames(path) if f.stream == "color"]
    assert len(numbers) == summary.frames < 0.6 * due  # the stall cut the recording short
    assert due - 3 <= summary.frames + summary.grab_errors <= due + 2


def test_the_file_has_its_final_name_only_after_stop(camera: SimCamera, tmp_path: Path) -> None:
    episode = tmp_path / "episode"
    episode.mkdir()
    path = episode / "scene.db3"
    camera.start_recording(path)
    time.sleep(0.3)
    assert not path.exists()
    assert [p.name for p in episode.iterdir()] == [partial_path_for(path).name]
    summary = camera.stop_recording()
    assert [p.name for p in episode.iterdir()] == ["scene.db3"]
    assert summary.path == path and summary.frames > 0

    # A second recording restarts the frame numbers.
    second, _ = _record(camera, episode / "again.db3", 0.3)
    numbers = [f.frame_number for f in read_realsense_frames(second.path) if f.stream == "color"]
    assert numbers == list(range(second.frames))


def test_two_cameras_at_once(tmp_path: Path) -> None:
    offsets = {"left": 1_000_000_000, "right": 9_000_000_000}
    cameras = [SimCamera(name, serial=f"sim-{name}", seed=i, clock_offset_ns=offsets[name])
               for i, name in enumerate(offsets)]  # fmt: skip
    for cam in cameras:
        cam.open()
    try:
        for cam in cameras:
            cam.start_recording(tmp_path / f"{cam.name}.db3")
        time.sleep(1.0)
        summaries = {cam.name: cam.stop_recording() for cam in cameras}
    finally:
        for cam in cameras:
            cam.close()
    first_ns: dict[str, int] = {}
    for name, summary in summaries.items():
        frames = list(read_realsense_frames(summary.path))
        color = _by_stream(frames, "color")
        assert [f.frame_number for f in color] == list(range(summary.frames))
        assert len(_by_stream(frames, "depth")) == summary.frames > 20
        assert summary.first_timestamp_ns is not None
        first_ns[name] = summary.first_timestamp_ns
    assert first_ns["right"] - first_ns["left"] == pytest.approx(8e9, abs=0.2e9)


def test_misuse_is_reported(tmp_path: Path) -> None:
    camera = SimCamera("scene")
    with pytest.raises(CameraError, match="not open"):
        camera.start_recording(tmp_path / "x.db3")
    with pytest.raises(CameraError, match="not open"):
        camera.grab()
    with camera:
        with pytest.raises(ValueError, match=r"\.db3"):
            camera.start_recording(tmp_path / "x.bag")
        (tmp_path / "taken.db3").write_bytes(b"")
        with pytest.raises(CameraError, match="already exists"):
            camera.start_recording(tmp_path / "taken.db3")
        with pytest.raises(CameraError, match="not recording"):
            camera.stop_recording()
        camera.start_recording(tmp_path / "x.db3")
        with pytest.raises(CameraError, match="already recording"):
            camera.start_recording(tmp_path / "y.db3")
        time.sleep(0.2)
    # Closing while recording finishes the file rather than losing it.
    assert count_container_frames(tmp_path / "x.db3")["color"] > 0
    assert not partial_path_for(tmp_path / "x.db3").exists()
    assert camera.intrinsics().fx == pytest.approx(640 / (2 * math.tan(math.radians(28))))


def test_a_failing_pose_source_is_counted_and_logged_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(host_ns: int) -> npt.NDArray[np.float64]:
        raise RuntimeError("follower state unavailable")

    with SimCamera("scene", pose_source=broken) as camera:
        camera.start_recording(tmp_path / "x.db3")
        time.sleep(0.3)
        summary = camera.stop_recording()
    assert summary.frames == 0 and summary.grab_errors >= 5
    failures = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(failures) == 1 and "failed to produce a frame" in failures[0].getMessage()


class StarvedClock:
    """The host clocks as a starved camera thread sees them: after every `every`-th reading
    of either clock the thread loses `pause_ns` (both clocks jump ahead together, as when it
    is preempted between two readings). Deterministic: no real waiting."""

    def __init__(self, every: int, pause_ns: int) -> None:
        self.every, self.pause_ns = every, pause_ns
        self.shift_ns = 0
        self.readings = 0
        self.pauses = 0

    def _read(self, now_ns: int) -> int:
        value = now_ns + self.shift_ns
        if threading.current_thread().name.startswith("sim-camera-"):
            self.readings += 1
            if self.readings % self.every == 0:
                self.shift_ns += self.pause_ns
                self.pauses += 1
        return value

    def time_ns(self) -> int:
        return self._read(time.time_ns())

    def monotonic_ns(self) -> int:
        return self._read(time.monotonic_ns())


def test_a_starved_thread_never_stamps_a_frame_before_the_previous(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A thread preempted between reading the host and the monotonic clock used to date its
    frame early by the pause: a recording whose timestamps went back."""
    clock = StarvedClock(every=7, pause_ns=50_000_000)
    monkeypatch.setattr("raiden_platform.devices.sim.camera.time", clock)
    path = tmp_path / "starved.db3"
    with SimCamera("starved", width=160, height=120, queue_size=64) as camera:
        camera.start_recording(path)
        time.sleep(1.0)
        summary = camera.stop_recording()
    assert clock.pauses >= 5 and summary.frames >= 20
    for stream in ("color", "depth"):
        stamps = [f.timestamp_ms for f in read_container_frames(path, stream)]
        assert len(stamps) == summary.frames
        assert all(b > a for a, b in itertools.pairwise(stamps)), stream


def test_jitter_never_reorders_frames(tmp_path: Path) -> None:
    path = tmp_path / "jittery.db3"
    with SimCamera("jittery", width=160, height=120, seed=3, timestamp_jitter_ns=20_000_000,
                   queue_size=64) as camera:  # fmt: skip
        camera.start_recording(path)
        time.sleep(1.0)
        summary = camera.stop_recording()
    stamps = [f.timestamp_ms for f in read_container_frames(path, "color")]
    assert len(stamps) == summary.frames >= 20
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert np.diff(stamps).std() > 5  # the jitter is still there, only bounded
