"""ZedCamera against the FAKE pyzed.sl in tests/fakes (the real SDK needs CUDA and a ZED)."""

from __future__ import annotations

import base64
import json
import logging
import os
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from itertools import pairwise
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from mcap.reader import make_reader

from raiden_platform.devices.zed import ZedCamera
from raiden_platform.errors import CameraError, ConfigError, DeviceNotFoundError
from tests.fixtures.pyzed_fake import FAKES, fake_pyzed

SERIAL = 38486288
TOPIC = f"Camera_SN{SERIAL}/side_by_side"
FPS = 60  # keeps the tests quick; the fake paces frames on host time


@pytest.fixture
def sl(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    """A fresh fake pyzed.sl with one ZED attached, on sys.path for this test only."""
    yield from fake_pyzed(monkeypatch, SERIAL)


@pytest.fixture
def out(tmp_path: Path) -> Path:
    """An empty directory for recordings (tmp_path also holds the conftest's cwd)."""
    path = tmp_path / "episode"
    path.mkdir()
    return path


@pytest.fixture
def camera(sl: ModuleType) -> Iterator[ZedCamera]:
    cam = ZedCamera("scene", serial=str(SERIAL), fps=FPS)
    cam.open()
    yield cam
    cam.close()


def _record(cam: ZedCamera, path: Path, grabs: int) -> list[object]:
    cam.start_recording(path)
    return [cam.grab() for _ in range(grabs)]


def _messages(path: Path, topic: str) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [
            (ch.message_encoding, msg.log_time, msg.data)
            for _, ch, msg in make_reader(f).iter_messages(topics=[topic])
        ]


def test_importing_the_module_does_not_import_pyzed() -> None:
    code = (
        "import sys, raiden_platform.devices.zed\n"
        "assert not [m for m in sys.modules if m.split('.')[0] == 'pyzed'], sys.modules\n"
    )
    # Even with the fake importable, only constructing a camera may import it.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(FAKES), *sys.path])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


def test_missing_sdk_is_one_clear_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyzed", None)  # makes `import pyzed.sl` fail
    with pytest.raises(CameraError) as info:
        ZedCamera("scene", serial=SERIAL)
    message = str(info.value)
    assert "\n" not in message
    assert "pyzed.sl" in message and "PyPI" in message and "'scene'" in message
    assert info.value.device == "scene"


def test_open_passes_the_configuration(sl: ModuleType, camera: ZedCamera) -> None:
    init = sl.hardware.opened_with[-1]
    assert init.serial_number == SERIAL
    assert init.camera_resolution is sl.RESOLUTION.HD720
    assert init.camera_fps == FPS
    assert init.depth_mode is sl.DEPTH_MODE.NEURAL
    assert init.coordinate_units is sl.UNIT.MILLIMETER
    assert camera.recording_extension == ".svo2"


def test_record_round_trip(sl: ModuleType, camera: ZedCamera, out: Path) -> None:
    path = out / "scene.svo2"
    camera.start_recording(path)
    (partial,) = out.iterdir()  # only a temporary name while recording
    assert partial.name.startswith(".scene.partial-") and partial.suffix == ".svo2"
    frames = [camera.grab() for _ in range(12)]
    summary = camera.stop_recording()

    assert all(f is not None for f in frames)
    got = [f for f in frames if f is not None]
    assert [f.index for f in got] == list(range(12))
    stamps = [f.timestamp_ns for f in got]
    assert all(b > a for a, b in pairwise(stamps))
    assert all(abs(f.host_ns - f.timestamp_ns) < 1e9 for f in got)  # both host epoch ns
    counters = [sl.frame_counter(f.color) for f in got]
    assert all(b > a for a, b in pairwise(counters))
    first = got[0]
    assert first.color.shape == (720, 1280, 3) and first.color.dtype == np.uint8
    assert first.color.flags.c_contiguous
    assert first.color[100, 300, 2] == 300 % 256  # the fake's blue x-ramp, now channel 2
    assert first.depth is not None and first.depth.dtype == np.uint16
    assert first.depth[0, 0] == 0 and first.depth[-1, -1] == 0  # NaN and inf -> unknown
    assert 400 <= first.depth[-1, 0] <= 4000

    assert summary.path == path and summary.frames == 12 and summary.grab_errors == 0
    assert (summary.first_timestamp_ns, summary.last_timestamp_ns) == (stamps[0], stamps[-1])
    assert sorted(p.name for p in out.iterdir()) == ["scene.svo2"]

    assert path.read_bytes()[:8] == b"\x89MCAP0\r\n"
    video = _messages(path, TOPIC)
    assert len(video) == 12
    assert {encoding for encoding, _, _ in video} == {"zed_sdk_encoded"}
    assert [log_time for _, log_time, _ in video] == stamps
    for index, (_, log_time, data) in enumerate(video):
        total, size = struct.unpack_from("<II", data)
        assert total == len(data) - 4 == 4 + size + 56
        footer = struct.unpack("<IIIiiiQIiiIi4x", data[-56:])
        assert footer[:2] == (2 * 1280, 720)  # side-by-side width
        assert (footer[6], footer[7], footer[10]) == (log_time, size, index)
    ((_, _, header),) = _messages(path, "svo_header")
    binary = base64.b64decode(json.loads(header)["header"])
    assert len(binary) == 128 and struct.unpack_from("<4I", binary) == (1280, 720, SERIAL, FPS)
    ((_, _, footer_json),) = _messages(path, "svo_footer")
    assert json.loads(footer_json) == {TOPIC: stamps}


@pytest.mark.parametrize("compression", ["H264", "H265", "LOSSLESS"])
def test_compression_reaches_the_sdk(sl: ModuleType, out: Path, compression: str) -> None:
    with ZedCamera("scene", serial=SERIAL, fps=FPS, compression=compression) as cam:
        _record(cam, out / "scene.svo2", 2)
        cam.stop_recording()
    params = sl.hardware.recordings[-1]
    assert params.compression_mode is sl.SVO_COMPRESSION_MODE[compression]
    assert Path(params.video_filename).parent == out


def test_without_depth(sl: ModuleType) -> None:
    with ZedCamera("scene", serial=SERIAL, fps=FPS, depth_mode="NONE") as cam:
        frame = cam.grab()
    assert frame is not None and frame.depth is None
    assert sl.hardware.opened_with[-1].depth_mode is sl.DEPTH_MODE.NONE


def test_grab_errors_are_counted_and_logged_sparingly(
    sl: ModuleType, camera: ZedCamera, out: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sl.hardware.grab_fail_every = 3
    path = out / "scene.svo2"
    with caplog.at_level(logging.WARNING, logger="raiden_platform.devices.zed"):
        frames = _record(camera, path, 9)
        summary = camera.stop_recording()
    assert [f is None for f in frames] == [False, False, True] * 3
    assert (summary.frames, summary.grab_errors) == (6, 3)
    assert len(_messages(path, TOPIC)) == 6
    warnings = [r for r in caplog.records if "grab failed" in r.getMessage()]
    assert len(warnings) == 1 and "CORRUPTED_FRAME" in warnings[0].getMessage()


def test_clock_samples_at_start_while_recording_and_at_stop(camera: ZedCamera, out: Path) -> None:
    camera.clock_sample_interval_s = 0.05
    camera.start_recording(out / "scene.svo2")
    deadline = time.monotonic() + 0.3
    while time.monotonic() < deadline:
        camera.grab()
    summary = camera.stop_recording()
    samples = summary.clock_samples
    assert len(samples) >= 4  # start, several periodic, stop
    assert all(b.host_ns > a.host_ns for a, b in pairwise(samples))
    assert all(abs(s.host_ns - s.camera_ns) < 50_000_000 for s in samples)  # same clock
    everything = camera.clock_samples()
    assert everything[-len(samples) :] == list(samples) and len(everything) > len(samples)


def test_timestamp_is_the_sdk_clock_and_intrinsics_come_from_left_cam(
    camera: ZedCamera,
) -> None:
    assert abs(camera.timestamp_ns() - time.time_ns()) < 50_000_000
    intrinsics = camera.intrinsics()
    assert (intrinsics.width, intrinsics.height) == (1280, 720)
    assert intrinsics.fx == pytest.approx(0.55 * 1280) and intrinsics.ppx == 639.5
    assert intrinsics.model == "none"  # rectified images, as the reader says (optics.from_zed)
    assert intrinsics.coeffs == (0.0,) * 5


def test_absent_serial_lists_the_connected_ones(sl: ModuleType) -> None:
    sl.hardware.attached[12345] = sl.MODEL.ZED2i
    with pytest.raises(DeviceNotFoundError) as info:
        ZedCamera("wrist", serial=999).open()
    message = str(info.value)
    assert "999" in message and "'wrist'" in message
    assert f"12345, {SERIAL}" in message

    sl.hardware.attached.clear()
    with pytest.raises(DeviceNotFoundError, match=r"connected ZED serials: none"):
        ZedCamera("wrist", serial=SERIAL).open()


def test_open_error_code_names_the_camera(sl: ModuleType) -> None:
    sl.hardware.open_error = sl.ERROR_CODE.CAMERA_FAILED_TO_SETUP
    with pytest.raises(CameraError) as info:
        ZedCamera("scene", serial=SERIAL).open()
    assert "'scene'" in str(info.value) and "CAMERA_FAILED_TO_SETUP" in str(info.value)
    assert info.value.device == "scene"


def test_enable_recording_error_leaves_no_file(
    sl: ModuleType, camera: ZedCamera, out: Path
) -> None:
    sl.hardware.recording_error = sl.ERROR_CODE.SVO_RECORDING_ERROR
    with pytest.raises(CameraError, match=r"'scene'.*enable_recording.*SVO_RECORDING_ERROR"):
        camera.start_recording(out / "scene.svo2")
    assert list(out.iterdir()) == []
    sl.hardware.recording_error = None
    camera.start_recording(out / "scene.svo2")  # not stuck "recording"
    camera.stop_recording()


def test_close_while_recording_never_uses_the_final_name(camera: ZedCamera, out: Path) -> None:
    _record(camera, out / "scene.svo2", 3)
    camera.close()
    (left_over,) = out.iterdir()
    assert left_over.name.startswith(".scene.partial-")
    assert len(_messages(left_over, TOPIC)) == 3  # finished by the SDK, kept for recovery


def test_recording_refuses_bad_targets(camera: ZedCamera, out: Path) -> None:
    existing = out / "old.svo2"
    existing.write_bytes(b"keep me")
    with pytest.raises(FileExistsError):
        camera.start_recording(existing)
    with pytest.raises(ValueError, match=r"\.svo2"):
        camera.start_recording(out / "scene.mp4")
    with pytest.raises(CameraError, match="without start_recording"):
        camera.stop_recording()
    assert existing.read_bytes() == b"keep me"


def test_calls_need_an_open_camera(sl: ModuleType) -> None:
    cam = ZedCamera("scene", serial=SERIAL)
    for call in (cam.grab, cam.timestamp_ns, cam.intrinsics):
        with pytest.raises(CameraError, match="not open"):
            call()
    cam.close()  # harmless when never opened


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"serial": "SN123"}, "serial must be a number"),
        ({"resolution": "HD999"}, "RESOLUTION 'HD999' is not one of HD2K"),
        ({"depth_mode": "MAGIC"}, "DEPTH_MODE 'MAGIC'"),
        ({"compression": "MJPEG"}, "compression 'MJPEG'"),
        ({"fps": 0}, "fps must be positive"),
    ],
)
def test_bad_configuration(sl: ModuleType, kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ZedCamera("scene", **{"serial": SERIAL, **kwargs})  # type: ignore[arg-type]
