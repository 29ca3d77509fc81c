"""The RealSense reader on recordings made by the sim camera (the SDK's own recorder), and on
a `.bag` an older SDK recorded (committed as a fixture)."""

from __future__ import annotations

import shutil
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.conversion.readers import realsense_reader
from raiden_platform.conversion.readers.realsense_reader import (
    RealSenseFrame,
    count_container_frames,
    read_realsense_frames,
)
from raiden_platform.devices.camera import RecordingSummary
from raiden_platform.devices.sim.camera import SimCamera
from raiden_platform.devices.sim.scene import ARM_COLOURS
from raiden_platform.errors import EpisodeDataError
from tests.fixtures.realsense_bag import (
    OLD_BAG,
    miscounted_bag,
    old_bag_sidecar,
    sha256_of,
    unindexed_bag,
)

pytest.importorskip("pyrealsense2")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> RecordingSummary:
    path = tmp_path_factory.mktemp("recording") / "scene.db3"
    with SimCamera("scene", seed=4, clock_offset_ns=3_000_000_000) as camera:
        camera.start_recording(path)
        time.sleep(0.8)
        return camera.stop_recording()


def _copy(recording: RecordingSummary, tmp_path: Path, name: str = "copy.db3") -> Path:
    return Path(shutil.copy(recording.path, tmp_path / name))


def test_reads_back_every_frame(recording: RecordingSummary) -> None:
    frames = list(read_realsense_frames(recording.path))
    n = recording.frames
    assert n > 15
    assert count_container_frames(recording.path) == {"color": n, "depth": n}
    for stream in ("color", "depth"):
        numbers = [f.frame_number for f in frames if f.stream == stream]
        assert numbers == list(range(n))
    color = next(f for f in frames if f.stream == "color")
    depth = next(f for f in frames if f.stream == "depth")
    assert color.data.shape == (480, 640, 3) and color.data.dtype == np.uint8
    assert depth.data.shape == (480, 640) and depth.data.dtype == np.uint16
    assert color.depth_units is None and depth.depth_units == 0.001
    assert color.timestamp_domain == "hardware_clock"
    assert color.timestamp_ms * 1e6 == pytest.approx(recording.first_timestamp_ns, abs=1)
    # RGB order: the left arm is drawn in ARM_COLOURS[0] (R, G, B).
    assert (color.data == np.array(ARM_COLOURS[0], np.uint8)).all(axis=-1).sum() > 100
    assert color.data.flags.owndata and depth.data.flags.owndata  # copies, not SDK memory


def test_reading_twice_gives_the_same_frames(recording: RecordingSummary) -> None:
    def key(frames: list[RealSenseFrame]) -> list[tuple[str, int, float, bytes]]:
        return sorted((f.stream, f.frame_number, f.timestamp_ms, f.data.tobytes()) for f in frames)

    assert key(list(read_realsense_frames(recording.path))) == key(
        list(read_realsense_frames(recording.path))
    )


def test_stopping_early_releases_the_playback(recording: RecordingSummary) -> None:
    frames = read_realsense_frames(recording.path)
    assert [next(frames).stream for _ in range(3)]
    frames.close()
    assert len(list(read_realsense_frames(recording.path))) == 2 * recording.frames


def _truncate_half(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _truncate_to_header(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:4096])


def _garbage(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(100_000))


def _empty(path: Path) -> None:
    path.write_bytes(b"")


@pytest.mark.parametrize("damage", [_truncate_half, _truncate_to_header, _garbage, _empty])
def test_a_damaged_file_is_a_clear_error(
    damage: Callable[[Path], None], recording: RecordingSummary, tmp_path: Path
) -> None:
    path = _copy(recording, tmp_path)
    damage(path)
    started = time.monotonic()
    with pytest.raises(EpisodeDataError, match=r"copy\.db3") as error:
        list(read_realsense_frames(path))
    assert error.value.path == str(path)
    assert time.monotonic() - started < 5
    with pytest.raises(EpisodeDataError, match=r"copy\.db3"):
        count_container_frames(path)


def test_a_corrupt_frame_is_not_a_silent_gap(recording: RecordingSummary, tmp_path: Path) -> None:
    """A damaged payload makes the SDK end playback early without a word; the count of the
    container's messages turns that into an error."""
    path = _copy(recording, tmp_path)
    with sqlite3.connect(path) as db:
        (message_id,) = db.execute(
            "SELECT messages.id FROM messages JOIN topics ON topics.id = messages.topic_id"
            " WHERE topics.name LIKE '%Color_0/image/data%' ORDER BY timestamp LIMIT 1 OFFSET 5"
        ).fetchone()
        db.execute("UPDATE messages SET data = substr(data, 1, 60) WHERE id = ?", (message_id,))
    db.close()
    with pytest.raises(EpisodeDataError, match=r"delivered \d+ of \d+ color"):
        list(read_realsense_frames(path))


def test_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(EpisodeDataError, match="no such file"):
        list(read_realsense_frames(tmp_path / "absent.db3"))
    with pytest.raises(EpisodeDataError, match="no such file"):
        count_container_frames(tmp_path / "absent.db3")
    with pytest.raises(EpisodeDataError, match="no such file"):
        count_container_frames(tmp_path / "absent.bag")
    with pytest.raises(EpisodeDataError, match=r"only \.db3 \(rosbag2 SQLite\) and \.bag"):
        count_container_frames(tmp_path / "zed.svo2")


def test_a_recording_without_frames_counts_zero(tmp_path: Path) -> None:
    path = tmp_path / "empty.db3"
    with SimCamera("scene", fps=1) as camera:
        assert camera.grab(2.0) is not None  # the next frame is due a second later
        camera.start_recording(path)
        assert camera.stop_recording().frames == 0
    assert count_container_frames(path) == {"color": 0, "depth": 0}
    assert list(read_realsense_frames(path, stall_timeout_s=2.0)) == []


def test_reads_every_frame_of_a_bag_from_sdk_2_56() -> None:
    """A ROS1 .bag recorded by pyrealsense2 2.56.5 (tests/fixtures/old_bag), read with the
    installed SDK: every frame, exactly as pushed into the recorder."""
    sidecar = old_bag_sidecar()
    frames = list(read_realsense_frames(OLD_BAG))
    expected = sidecar["frames"]
    for stream in ("color", "depth"):
        got = [f for f in frames if f.stream == stream]
        assert [f.frame_number for f in got] == [e["frame_number"] for e in expected]
        # Kept to the nanosecond: the ms value can differ from the pushed one in its last bit.
        assert [round(f.timestamp_ms * 1e6) for f in got] == [e["timestamp_ns"] for e in expected]
        assert [f.timestamp_ms for f in got] == pytest.approx(
            [e["timestamp_ms"] for e in expected], abs=1e-6
        )
        assert {f.timestamp_domain for f in got} == {sidecar["timestamp_domain"]}
        assert [sha256_of(f.data) for f in got] == [e[f"{stream}_sha256"] for e in expected]
    color = next(f for f in frames if f.stream == "color")
    depth = next(f for f in frames if f.stream == "depth")
    size = sidecar["intrinsics"]["color"]
    height, width = size["height"], size["width"]
    assert color.data.shape == (height, width, 3) and color.data.dtype == np.uint8
    assert depth.data.shape == (height, width) and depth.data.dtype == np.uint16
    assert depth.depth_units == sidecar["depth_units_m"] and color.depth_units is None
    assert color.png is None  # a .bag stores raw pixels: nothing to keep encoded


def test_a_damaged_chunk_in_a_bag_is_not_a_silent_gap(tmp_path: Path) -> None:
    """The SDK stops at a damaged chunk without a word; the bag's index says how many frames
    there are, so the ones lost after it are an error."""
    data = bytearray(OLD_BAG.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside an LZ4 chunk of image messages
    path = tmp_path / "damaged.bag"
    path.write_bytes(bytes(data))
    n = len(old_bag_sidecar()["frames"])
    lost = rf"damaged\.bag: the SDK delivered \d+ of {n} color"
    with pytest.raises(EpisodeDataError, match=lost):
        list(read_realsense_frames(path))


def test_a_bag_that_holds_fewer_frames_than_its_index_says(tmp_path: Path) -> None:
    path = miscounted_bag(tmp_path / "miscounted.bag")
    n = len(old_bag_sidecar()["frames"])
    with pytest.raises(EpisodeDataError, match=rf"delivered {n} of {n + 1} color"):
        list(read_realsense_frames(path))


@pytest.mark.parametrize("cut", ["half", "unindexed"])
def test_a_truncated_bag_is_a_clear_error(cut: str, tmp_path: Path) -> None:
    path = tmp_path / "cut.bag"
    if cut == "half":
        data = OLD_BAG.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        unindexed_bag(path)
    started = time.monotonic()
    with pytest.raises(EpisodeDataError, match=r"cut\.bag: not a readable ROS1 bag") as error:
        list(read_realsense_frames(path))
    assert error.value.path == str(path)
    assert time.monotonic() - started < 5  # found before playback starts


def test_a_whole_bag_ends_when_its_last_frame_is_in(monkeypatch: pytest.MonkeyPatch) -> None:
    """Counted, a healthy bag needs no quiet spell to end: with a minute of grace, reading it
    still takes well under that."""
    monkeypatch.setattr(realsense_reader, "_END_GRACE_S", 60.0)
    started = time.monotonic()
    frames = list(read_realsense_frames(OLD_BAG))
    assert len(frames) == 2 * len(old_bag_sidecar()["frames"])
    assert time.monotonic() - started < 20
