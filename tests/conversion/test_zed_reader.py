"""ZedReader against the FAKE pyzed.sl in tests/fakes (the real SDK needs CUDA and a ZED).

Recordings come from the fake's own recorder, through the live driver (`ZedCamera`) or its
SVO2-like writer directly, and are played back through the fake's SVO playback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from raiden_platform.conversion.readers.zed_reader import ZedReader
from raiden_platform.devices.zed import ZedCamera
from raiden_platform.errors import ConfigError, EpisodeDataError
from tests.fixtures.pyzed_fake import FAKES, fake_pyzed

SERIAL = 38486288
FPS = 60  # keeps live recording quick; the fake paces frames on host time
T0_NS = 1_770_000_000_000_000_000
WIDTH, HEIGHT = 640, 360  # the fake's counter needs 512 px; small frames keep tests quick


@pytest.fixture
def sl(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    """A fresh fake pyzed.sl with one ZED attached, on sys.path for this test only."""
    yield from fake_pyzed(monkeypatch, SERIAL)


def _record_live(sl: ModuleType, path: Path, grabs: int) -> list[tuple[int, int, np.ndarray]]:
    """Record through the live driver; (camera frame counter, timestamp, RGB) per frame."""
    with ZedCamera("scene", serial=SERIAL, fps=FPS) as camera:
        camera.start_recording(path)
        grabbed = [camera.grab() for _ in range(grabs)]
        camera.stop_recording()
    frames = [f for f in grabbed if f is not None]
    assert len(frames) == grabs
    return [(sl.frame_counter(f.color), f.timestamp_ns, f.color) for f in frames]


def _write(sl: ModuleType, path: Path, stamps: list[int], numbers: list[int]) -> Path:
    """An SVO2-like file straight from the fake's writer, with chosen times and counters."""
    size = sl.Resolution(WIDTH, HEIGHT)
    writer = sl._Svo2LikeWriter(str(path), SERIAL, size, 30, sl.SVO_COMPRESSION_MODE.H264)
    for stamp, number in zip(stamps, numbers, strict=True):
        writer.add_frame(stamp, number)
    writer.finish()
    return path


def _regular(n: int) -> list[int]:
    return [T0_NS + i * 33_333_333 for i in range(n)]


@pytest.fixture
def svo(sl: ModuleType, tmp_path: Path) -> Path:
    """Ten frames whose camera counters skip (100, 101, 103, ...), as a camera dropping does."""
    numbers = [100, 101, 103, 104, 105, 108, 109, 110, 111, 112]
    return _write(sl, tmp_path / "scene.svo2", _regular(10), numbers)


def test_importing_the_module_does_not_import_pyzed() -> None:
    code = (
        "import sys, raiden_platform.conversion.readers.zed_reader\n"
        "assert not [m for m in sys.modules if m.split('.')[0] == 'pyzed'], sys.modules\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(FAKES), *sys.path])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


def test_a_live_recording_reads_back_frame_for_frame(sl: ModuleType, tmp_path: Path) -> None:
    path = tmp_path / "scene.svo2"
    live = _record_live(sl, path, 12)
    with ZedReader(path) as reader:
        frames = list(reader.frames())
        info = reader.info
    assert len(frames) == 12 == info.expected_frames
    assert [f.frame_number for f in frames] == list(range(12))  # SVO positions
    # The picture at each position is the one recorded there (the live camera may skip).
    assert [sl.frame_counter(f.color) for f in frames] == [n for n, _, _ in live]
    assert [f.timestamp_ns for f in frames] == [t for _, t, _ in live]
    for frame, (_, _, color) in zip(frames, live, strict=True):
        assert frame.color.dtype == np.uint8 and frame.color.flags.c_contiguous
        np.testing.assert_array_equal(frame.color, color)  # RGB, as the live driver gives
    assert frames[0].color[100, 300].tolist()[2] == 300 % 256  # the fake's blue x-ramp
    assert all(f.depth_mm is not None and f.depth_mm.shape == (720, 1280) for f in frames)

    assert (info.model, info.serial, info.fps, info.clock) == ("ZED2i", str(SERIAL), 60.0, "host")
    assert info.has_depth and info.extra["container_frames"] == 12
    color = info.color
    assert (color.width, color.height) == (1280, 720)
    assert (color.fx, color.fy) == (pytest.approx(0.55 * 1280), pytest.approx(0.55 * 1280))
    assert (color.ppx, color.ppy) == (639.5, 359.5)
    assert color.model == "none" and color.coeffs == (0.0,) * 5  # rectified: no distortion


@pytest.mark.parametrize("depth_mode", ["NEURAL", "NEURAL_LIGHT", "NONE"])
def test_opens_for_playback_with_the_configured_depth(
    sl: ModuleType, svo: Path, depth_mode: str
) -> None:
    with ZedReader(svo, depth_mode=depth_mode) as reader:
        next(reader.frames())
    init = sl.hardware.opened_with[-1]
    assert init.svo_input_filename == str(svo)
    assert init.svo_real_time_mode is False
    assert init.depth_mode is sl.DEPTH_MODE[depth_mode]
    assert init.coordinate_units is sl.UNIT.MILLIMETER


def test_timestamps_and_counters_are_the_recorded_ones(sl: ModuleType, svo: Path) -> None:
    with ZedReader(svo) as reader:
        frames = list(reader.frames())
    assert [f.timestamp_ns for f in frames] == _regular(10)
    assert [sl.frame_counter(f.color) for f in frames] == [
        100, 101, 103, 104, 105, 108, 109, 110, 111, 112,
    ]  # fmt: skip
    assert [f.frame_number for f in frames] == list(range(10))
    assert frames[0].color.shape == (HEIGHT, WIDTH, 3)


def test_depth_becomes_rounded_uint16_millimetres(sl: ModuleType, svo: Path) -> None:
    with ZedReader(svo) as reader:
        frames = list(reader.frames())
    for frame in frames:
        counter = sl.frame_counter(frame.color)
        plane = sl._depth_plane(WIDTH, HEIGHT, 1.0, counter)  # what the SDK hands out, mm
        valid = np.isfinite(plane) & (plane > 0) & (plane <= 65535)
        expected = np.where(valid, np.rint(np.where(valid, plane, 0)), 0).astype(np.uint16)
        assert frame.depth_mm is not None and frame.depth_mm.dtype == np.uint16
        np.testing.assert_array_equal(frame.depth_mm, expected)
    depth = frames[0].depth_mm
    assert depth is not None
    assert depth[0, 0] == 0 and depth[-1, -1] == 0 and depth[-1, -2] == 0  # NaN, inf, too far
    # The first frame's counter is 100, so no offset: 400 + 3600/639 mm = 405.63 mm.
    assert depth[-1, 1] == 406  # rounded, not truncated
    assert frames[2].depth_mm is not None and frames[2].depth_mm[-1, 1] == 409  # counter 103


def test_depth_mode_none_gives_no_depth(sl: ModuleType, svo: Path) -> None:
    with ZedReader(svo, depth_mode="NONE") as reader:
        frames = list(reader.frames())
        assert not reader.info.has_depth
    assert len(frames) == 10 and all(f.depth_mm is None for f in frames)


def test_a_corrupt_frame_raises_naming_file_position_and_code(
    sl: ModuleType, svo: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    closed: list[object] = []
    real_close = sl.Camera.close
    monkeypatch.setattr(sl.Camera, "close", lambda self: (closed.append(self), real_close(self)))
    sl.hardware.svo_grab_errors[4] = sl.ERROR_CODE.CORRUPTED_FRAME
    read: list[int] = []
    reader = ZedReader(svo)  # no `with`: frames() itself closes the SDK camera on an error
    with pytest.raises(EpisodeDataError) as caught:
        read.extend(f.frame_number for f in reader.frames())
    message = str(caught.value)
    assert str(svo) in message and "frame 4" in message and "CORRUPTED_FRAME" in message
    assert caught.value.path == str(svo) and "\n" not in message
    assert read == [0, 1, 2, 3]
    assert len(closed) == 1  # closed, not left holding the GPU until garbage collection
    reader.close()
    assert len(closed) == 1  # and only once


def test_fewer_frames_from_the_sdk_than_the_container_holds(sl: ModuleType, svo: Path) -> None:
    sl.hardware.svo_end_after = 7  # the SDK says END_OF_SVOFILE_REACHED three frames early
    with ZedReader(svo) as reader:
        frames = reader.frames()
        with pytest.raises(EpisodeDataError, match="delivered 7 frames; the container holds 10"):
            list(frames)


def test_stopping_early_is_not_an_error(sl: ModuleType, svo: Path) -> None:
    with ZedReader(svo) as reader:
        frames = reader.frames()
        first = next(frames)
        frames.close()  # type: ignore[attr-defined]
    assert first.frame_number == 0


def test_missing_sdk_is_one_clear_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "scene.svo2"  # the SDK is looked for first, so no file is needed
    monkeypatch.setitem(sys.modules, "pyzed", None)  # makes `import pyzed.sl` fail
    with pytest.raises(EpisodeDataError) as caught:
        ZedReader(path)
    message = str(caught.value)
    assert "\n" not in message and str(path) in message
    assert "ZED SDK is not installed" in message and "PyPI" in message
    assert caught.value.path == str(path)


@pytest.mark.parametrize("cut", [20, 300, "half"])
def test_a_truncated_file_is_refused_before_the_sdk_sees_it(
    sl: ModuleType, svo: Path, cut: int | str
) -> None:
    data = svo.read_bytes()
    svo.write_bytes(data[: len(data) // 2 if cut == "half" else len(data) - int(cut)])
    with pytest.raises(EpisodeDataError) as caught:
        ZedReader(svo)
    message = str(caught.value)
    assert str(svo) in message and "not a complete SVO2 recording" in message
    assert "cut short" in message and "\n" not in message
    assert sl.hardware.opened_with == []  # the (lenient) SDK would have played it


def test_a_file_the_sdk_cannot_open(sl: ModuleType, svo: Path) -> None:
    sl.hardware.open_error = sl.ERROR_CODE.INVALID_SVO_FILE
    with pytest.raises(EpisodeDataError, match=r"cannot open it: INVALID_SVO_FILE") as caught:
        ZedReader(svo)
    assert str(svo) in str(caught.value)


@pytest.mark.parametrize("content", [None, b"", b"not an svo2 file at all"])
def test_a_missing_or_foreign_file(sl: ModuleType, tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "scene.svo2"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(EpisodeDataError) as caught:
        ZedReader(path)
    assert caught.value.path == str(path) and str(path) in str(caught.value)
    assert sl.hardware.opened_with == []


def test_an_unknown_depth_mode_is_a_config_error(sl: ModuleType, svo: Path) -> None:
    with pytest.raises(ConfigError, match=r"DEPTH_MODE 'MAGIC' is not one of NONE, "):
        ZedReader(svo, depth_mode="MAGIC")


def test_frames_can_be_iterated_once_and_close_is_idempotent(sl: ModuleType, svo: Path) -> None:
    reader = ZedReader(svo)
    assert len(list(reader.frames())) == 10
    with pytest.raises(RuntimeError, match="only once"):
        reader.frames()
    reader.close()
    reader.close()
