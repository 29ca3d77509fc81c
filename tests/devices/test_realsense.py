"""RealSenseCamera without a RealSense: pure parts directly, the rest against a pyrealsense2
software device standing in for the hardware (it cannot show USB or firmware behaviour)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from raiden_platform.conversion.readers.realsense_reader import (
    count_container_frames,
    read_realsense_frames,
)
from raiden_platform.devices.realsense import (
    FrameClockSampler,
    FramePairer,
    RealSenseCamera,
    StreamFrame,
    recording_extension_for,
    select_device,
)
from raiden_platform.errors import CameraError, DeviceNotFoundError

rs = pytest.importorskip("pyrealsense2")

W, H, FPS = 640, 480, 30
CAMERA_CLOCK_START_MS = 81_234.5  # a camera's clock counts from its power-up


@pytest.mark.parametrize(
    ("version", "extension"),
    [("2.59.1", ".db3"), ("2.58.0", ".db3"), ("3.0.0", ".db3"), ("2.56.5.9235", ".bag"),
     ("2.55.1", ".bag"), ("2.57.7", ".bag")],
)  # fmt: skip
def test_recording_extension_follows_the_sdk(version: str, extension: str) -> None:
    assert recording_extension_for(version) == extension


def test_the_installed_sdk_records_db3() -> None:
    assert recording_extension_for(rs.__version__) == ".db3"  # 2.59 refuses .bag
    with pytest.raises(ValueError, match="version"):
        recording_extension_for("unknown")


def test_importing_the_backends_loads_no_sdk() -> None:
    code = (
        "import sys\n"
        "import raiden_platform.devices.realsense, raiden_platform.devices.sim.camera\n"
        "import raiden_platform.conversion.readers.realsense_reader\n"
        "assert 'pyrealsense2' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_missing_sdk_is_a_camera_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(CameraError, match="pyrealsense2 is not installed"):
        RealSenseCamera("wrist", serial="123")


def test_an_absent_camera_names_its_serial() -> None:
    camera = RealSenseCamera("wrist", serial="949122070011")
    with pytest.raises(DeviceNotFoundError, match=r"'wrist'.*'949122070011'.*present: none"):
        camera.open()


def test_select_device_lists_the_serials_present() -> None:
    devices = [_software_device("111"), _software_device("222")]
    assert select_device(devices, "222", "wrist", rs) is devices[1]
    with pytest.raises(DeviceNotFoundError, match=r"'333'.*present: 111, 222"):
        select_device(devices, "333", "wrist", rs)


def test_clock_sampler_keeps_the_least_latency_pair_per_window() -> None:
    sampler = FrameClockSampler(window_ns=1_000)
    assert sampler.offset_ns() is None
    for host_ns, latency_ns in [(0, 30), (300, 10), (600, 20), (1_100, 50), (1_500, 40)]:
        sampler.observe(host_ns + 5_000, host_ns - latency_ns)  # host clock 5 us ahead
    assert [(s.host_ns - 5_000, s.camera_ns) for s in sampler.samples] == [(300, 290)]
    assert sampler.offset_ns() == 5_040  # the open window's best so far
    sampler.flush()
    assert [s.host_ns - s.camera_ns for s in sampler.samples] == [5_010, 5_040]


def _pending(number: int, camera_ms: float, fill: int) -> StreamFrame:
    return StreamFrame(number, round(camera_ms * 1e6), time.time_ns(), np.full((2, 2), fill))


def test_pairer_matches_colour_and_depth_in_either_order() -> None:
    pairer = FramePairer(period_ns=33_333_333)
    assert pairer.add("color", _pending(0, 0.0, 1)) == []
    (first,) = pairer.add("depth", _pending(0, 0.5, 2))  # depth second
    assert first.index == 0 and first.depth is not None and first.depth[0, 0] == 2
    assert pairer.add("depth", _pending(1, 33.4, 3)) == []
    (second,) = pairer.add("color", _pending(1, 33.3, 4))  # depth first
    assert second.index == 1 and second.depth is not None and second.depth[0, 0] == 3
    # A colour frame whose depth never comes goes out alone when the next colour arrives.
    assert pairer.add("color", _pending(2, 66.7, 5)) == []
    (alone,) = pairer.add("color", _pending(3, 100.0, 6))
    assert alone.index == 2 and alone.depth is None
    # A depth frame older than the waiting colour frame is dropped, not paired.
    assert pairer.add("depth", _pending(2, 66.7, 7)) == []
    (third,) = pairer.add("depth", _pending(3, 100.1, 8))
    assert third.index == 3 and third.depth is not None and third.depth[0, 0] == 8


def _software_device(serial: str) -> Any:
    device = rs.software_device()
    device.register_info(rs.camera_info.name, "Intel RealSense D435 (software)")
    device.register_info(rs.camera_info.serial_number, serial)
    return device


class FakeRealSense:
    """A software device with a D400's two sensors, pushing frames at FPS from a thread."""

    def __init__(self, serial: str) -> None:
        self.device = _software_device(serial)
        self.streams: list[tuple[Any, Any, int]] = []
        for uid, (name, kind, fmt, bpp) in enumerate(
            [("Stereo Module", rs.stream.depth, rs.format.z16, 2),
             ("RGB Camera", rs.stream.color, rs.format.rgb8, 3)]
        ):  # fmt: skip
            stream = rs.video_stream()
            stream.type, stream.index, stream.uid, stream.fmt, stream.bpp = kind, 0, uid, fmt, bpp
            stream.width, stream.height, stream.fps = W, H, FPS
            intrinsics = rs.intrinsics()
            intrinsics.width, intrinsics.height = W, H
            intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy = 615.0, 615.5, 321, 239
            intrinsics.model, intrinsics.coeffs = rs.distortion.brown_conrady, [0.0] * 5
            stream.intrinsics = intrinsics
            sensor = self.device.add_sensor(name)
            self.streams.append((sensor, sensor.add_video_stream(stream), bpp))
        self.streams[0][0].add_read_only_option(rs.option.depth_units, 0.001)
        self.host_at_zero_ns = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.host_at_zero_ns = time.time_ns()
        start = time.monotonic()
        number = 0
        while not self._stop.is_set():
            timestamp_ms = CAMERA_CLOCK_START_MS + number * 1000 / FPS
            for sensor, profile, bpp in self.streams:
                frame = rs.software_video_frame()
                shape = (H, W) if bpp == 2 else (H, W, 3)
                frame.pixels = np.full(shape, number % 250, np.uint16 if bpp == 2 else np.uint8)
                frame.bpp, frame.stride, frame.timestamp = bpp, W * bpp, timestamp_ms
                frame.domain, frame.frame_number = rs.timestamp_domain.hardware_clock, number
                frame.profile = profile.as_video_stream_profile()
                if bpp == 2:
                    frame.depth_units = 0.001
                sensor.on_video_frame(frame)
            number += 1
            self._stop.wait(max(0.0, start + number / FPS - time.monotonic()))

    def __enter__(self) -> FakeRealSense:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def hardware() -> Iterator[FakeRealSense]:
    with FakeRealSense("017322071234") as fake:
        yield fake


def _camera(hardware: FakeRealSense, **options: int) -> RealSenseCamera:
    camera = RealSenseCamera("wrist", serial="017322071234", **options)
    camera._query_devices = lambda: [_software_device("999"), hardware.device]  # type: ignore[method-assign]
    return camera


def test_streams_and_records_through_the_sdk(hardware: FakeRealSense, tmp_path: Path) -> None:
    with _camera(hardware) as camera:
        assert camera.intrinsics().fx == 615.0 and camera.intrinsics().ppy == 239
        # The SDK's syncer may hand out the first frames before both sensors run: colour
        # alone. Within a few frames the pairs come.
        grabbed = (camera.grab(1.0) for _ in range(10))
        frame = next((f for f in grabbed if f is not None and f.depth is not None), None)
        assert frame is not None and frame.depth is not None
        assert frame.color.shape == (H, W, 3) and frame.depth.shape == (H, W)
        assert frame.color[0, 0, 0] == frame.depth[0, 0]  # the pair is one moment

        path = tmp_path / "wrist.db3"
        camera.start_recording(path)
        time.sleep(1.2)
        summary = camera.stop_recording()
        assert camera.grab(1.0) is not None  # streaming again after the recording

        # The camera's clock runs from its power-up; host - camera is the offset plus a
        # latency of a few milliseconds.
        offset_ns = hardware.host_at_zero_ns - round(CAMERA_CLOCK_START_MS * 1e6)
        assert len(summary.clock_samples) >= 2
        for sample in summary.clock_samples:
            assert 0 <= sample.host_ns - sample.camera_ns - offset_ns < 20_000_000
        assert abs(camera.timestamp_ns() - (time.time_ns() - offset_ns)) < 50_000_000

    color = [f for f in read_realsense_frames(path) if f.stream == "color"]
    assert len(color) == summary.frames == count_container_frames(path)["color"] > 25
    assert summary.grab_errors == 0
    numbers = [f.frame_number for f in color]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    assert summary.first_timestamp_ns == round(color[0].timestamp_ms * 1e6)
    assert summary.last_timestamp_ns == round(color[-1].timestamp_ms * 1e6)


def test_a_missing_stream_mode_is_a_camera_error(hardware: FakeRealSense) -> None:
    camera = _camera(hardware, fps=60)
    with pytest.raises(CameraError, match=r"'wrist'.*640x480@60"):
        camera.open()
