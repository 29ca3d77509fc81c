"""Frames read straight from a `.db3` container, on recordings made by the sim camera (the
SDK's own recorder): the same frames, numbers, timestamps and pixels as the SDK's playback,
and a damaged payload is an error, never a copied file."""

from __future__ import annotations

import shutil
import sqlite3
import struct
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.conversion.extract import extract_camera
from raiden_platform.conversion.readers import rosbag_frames
from raiden_platform.conversion.readers.realsense_frames import RealSenseReader
from raiden_platform.conversion.readers.realsense_reader import read_realsense_frames
from raiden_platform.conversion.readers.rosbag_frames import png_streams, read_container_frames
from raiden_platform.devices.camera import RecordingSummary
from raiden_platform.devices.sim.camera import SimCamera
from raiden_platform.errors import EpisodeDataError

pytest.importorskip("pyrealsense2")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> RecordingSummary:
    path = tmp_path_factory.mktemp("recording") / "scene.db3"
    with SimCamera("scene", seed=7, clock_offset_ns=2_000_000_000, sensor_noise=True) as camera:
        camera.start_recording(path)
        time.sleep(0.6)
        return camera.stop_recording()


def _pixels(stream: str, png: bytes | None) -> np.ndarray:
    assert png is not None
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return image[..., ::-1] if stream == "color" else image


@pytest.mark.parametrize("stream", ["color", "depth"])
def test_container_frames_are_what_playback_gives(recording: RecordingSummary, stream: str) -> None:
    assert png_streams(recording.path) == {"color", "depth"}
    stored = list(read_container_frames(recording.path, stream))
    played = [f for f in read_realsense_frames(recording.path) if f.stream == stream]
    assert len(stored) == len(played) == recording.frames > 10
    for ours, sdk in zip(stored, played, strict=True):
        assert ours.data is None and ours.png is not None
        assert (ours.frame_number, ours.timestamp_ms, ours.timestamp_domain) == (
            sdk.frame_number,
            sdk.timestamp_ms,
            sdk.timestamp_domain,
        )
        assert ours.depth_units == sdk.depth_units
        np.testing.assert_array_equal(_pixels(stream, ours.png), sdk.data)


def test_the_reader_keeps_colour_encoded_and_gives_what_playback_gives(
    recording: RecordingSummary,
) -> None:
    played = list(read_realsense_frames(recording.path))
    colors = [f for f in played if f.stream == "color"]
    depths = [f for f in played if f.stream == "depth"]
    with RealSenseReader(recording.path) as reader:
        frames = list(reader.frames())
    assert [f.frame_number for f in frames] == [f.frame_number for f in colors]
    for frame, color, depth in zip(frames, colors, depths, strict=True):
        assert frame.pixels is None and frame.color_png is not None
        assert frame.color_size == (480, 640)
        np.testing.assert_array_equal(frame.color, color.data)
        # The sim camera's depth is registered to colour, so alignment passes it through.
        np.testing.assert_array_equal(frame.depth_mm, depth.data)
    assert reader.unpaired_color == reader.unpaired_depth == 0


def _damage_payload(path: Path, stream: str, offset_from_end: int, position: int = 3) -> None:
    kind = "Color_0/image/data/compressed" if stream == "color" else "Depth_0/image/data/%"
    with sqlite3.connect(path) as db:
        (message_id, data) = db.execute(
            "SELECT m.id, m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
            " WHERE t.name LIKE ? ORDER BY m.id LIMIT 1 OFFSET ?",
            (f"%{kind}", position),
        ).fetchone()
        damaged = bytearray(data)
        damaged[len(damaged) - offset_from_end] ^= 0xFF
        db.execute("UPDATE messages SET data = ? WHERE id = ?", (bytes(damaged), message_id))
    db.close()


def test_a_damaged_colour_payload_is_an_error_naming_file_and_frame(
    recording: RecordingSummary, tmp_path: Path
) -> None:
    path = Path(shutil.copy(recording.path, tmp_path / "copy.db3"))
    _damage_payload(path, "color", offset_from_end=5000)  # inside the image data
    with pytest.raises(EpisodeDataError, match=r"copy\.db3: color frame 3 is damaged.*CRC"):
        list(read_container_frames(path, "color"))
    with pytest.raises(EpisodeDataError, match=r"copy\.db3"), RealSenseReader(path) as reader:
        list(reader.frames())


def test_a_damaged_depth_payload_is_an_error_naming_file_and_frame(
    recording: RecordingSummary, tmp_path: Path
) -> None:
    path = Path(shutil.copy(recording.path, tmp_path / "copy.db3"))
    _damage_payload(path, "depth", offset_from_end=3000)
    with (
        pytest.raises(EpisodeDataError, match=r"copy\.db3: depth frame 3 is damaged"),
        RealSenseReader(path) as reader,
    ):
        list(reader.frames())


def test_colour_not_stored_as_png_is_left_to_playback(tmp_path: Path) -> None:
    assert not png_streams(tmp_path / "absent.db3")
    (tmp_path / "old.bag").write_bytes(b"#ROSBAG V2.0\n")
    assert not png_streams(tmp_path / "old.bag")
    (tmp_path / "junk.db3").write_bytes(b"not sqlite")
    assert not png_streams(tmp_path / "junk.db3")


def test_an_unreadable_container_part_way_is_an_error_naming_the_file(
    recording: RecordingSummary, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SQLite reports a damaged b-tree page only when a read reaches it ("database disk image
    is malformed"), after the first frames came through."""
    real = rosbag_frames._messages

    class FailingAfterFive:
        def __init__(self, connection: sqlite3.Connection, topic: str) -> None:
            self._rows, self._read = real(connection, topic), 0

        def __iter__(self) -> FailingAfterFive:
            return self

        def __next__(self) -> object:
            if self._read == 5:
                raise sqlite3.DatabaseError("database disk image is malformed")
            self._read += 1
            return next(self._rows)

        def fetchone(self) -> object:
            return next(self, None)

    monkeypatch.setattr(rosbag_frames, "_messages", FailingAfterFive)
    with pytest.raises(EpisodeDataError, match=r"scene\.db3: \w+ frame 5: the container is "
                       r"unreadable \(database disk image is malformed\)") as caught:  # fmt: skip
        list(rosbag_frames.read_container_frames(recording.path, "color"))
    assert caught.value.path == str(recording.path)


def _undecodable_colour_payload(path: Path, position: int = 3) -> None:
    """A colour PNG whose image data is garbled but whose CRC is right (as if the encoder had
    written it so): it passes the CRC check and fails only when decoded."""
    with sqlite3.connect(path) as db:
        (message_id, data) = db.execute(
            "SELECT m.id, m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
            " WHERE t.name LIKE '%Color_0/image/data/compressed' ORDER BY m.id"
            " LIMIT 1 OFFSET ?",
            (position,),
        ).fetchone()
        start = data.find(b"\x89PNG")
        png = bytearray(data[start:])
        idat = png.find(b"IDAT") - 4
        (length,) = struct.unpack_from(">I", png, idat)
        png[idat + 8 + length // 2] ^= 0xFF
        png[idat + 9 + length // 2] ^= 0x55
        crc = zlib.crc32(bytes(png[idat + 4 : idat + 8 + length]))
        struct.pack_into(">I", png, idat + 8 + length, crc)
        db.execute(
            "UPDATE messages SET data = ? WHERE id = ?", (data[:start] + bytes(png), message_id)
        )
    db.close()


def test_a_turned_frame_that_does_not_decode_is_an_error_naming_file_and_frame(
    recording: RecordingSummary, tmp_path: Path
) -> None:
    path = Path(shutil.copy(recording.path, tmp_path / "garbled.db3"))
    _undecodable_colour_payload(path)
    with ThreadPoolExecutor(2) as pool, pytest.raises(EpisodeDataError) as caught:
        extract_camera(
            "scene", RealSenseReader(path), tmp_path / "out", pool, compression=1, rotate_180=True
        )
    assert "frame 3: its colour PNG does not decode" in str(caught.value)
