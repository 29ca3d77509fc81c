"""Colour frames of a `.db3` RealSense recording read from the container, still as PNG.

librealsense's rosbag2 recorder stores every colour frame as a lossless PNG
(`sensor_msgs/CompressedImage`, format "rgb8; png compressed bgr8": a PNG of the true RGB
image) next to a `std_msgs/String` metadata message holding the frame number, timestamp
and timestamp domain. A stored PNG of an 8-bit RGB frame already is a valid output file:
writing it as is saves decoding it and encoding it again, which is over half the CPU a
frame pair costs (about 15 ms at 640x480 on these cores). Every payload's chunk CRCs are
checked, so a damaged frame is an error naming the file, never a copied file.

The values are those the SDK's playback reports for the same frames (tests compare them).
"""

from __future__ import annotations

import contextlib
import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path

from raiden_platform.conversion.realsense_reader import RealSenseFrame
from raiden_platform.conversion.writers import check_png_chunks, png_rgb_size
from raiden_platform.errors import EpisodeDataError

_COLOR_IMAGES = "/device_%/sensor_%/Color_0/image/data/compressed"
_COLOR_METADATA = "/device_%/sensor_%/Color_0/image/metadata"
_CDR_HEADER = 4  # encapsulation kind + options, before the message's fields


def _error(path: Path, message: str) -> EpisodeDataError:
    return EpisodeDataError(f"{path}: {message}", path=str(path))


class _Cdr:
    """Just enough of ROS 2's CDR (little endian) to read strings and byte sequences."""

    def __init__(self, data: bytes) -> None:
        if data[:2] != b"\x00\x01":
            raise ValueError(f"not little-endian CDR (header {data[:4].hex()})")
        self._data = data
        self._offset = _CDR_HEADER

    def _uint32(self) -> int:
        self._offset += -(self._offset - _CDR_HEADER) % 4  # fields align from the header's end
        (value,) = struct.unpack_from("<I", self._data, self._offset)
        self._offset += 4
        return int(value)

    def skip(self, size: int) -> None:
        self._offset += size

    def sequence(self) -> bytes:
        size = self._uint32()
        if self._offset + size > len(self._data):
            raise ValueError("a field runs past the end of the message")
        value = self._data[self._offset : self._offset + size]
        self._offset += size
        return value

    def string(self) -> str:
        return self.sequence().rstrip(b"\x00").decode("utf-8")


def _png_payload(message: bytes) -> tuple[str, bytes]:
    """(format, data) of a CDR `sensor_msgs/CompressedImage`."""
    cdr = _Cdr(message)
    cdr.skip(8)  # header.stamp: sec, nanosec
    cdr.string()  # header.frame_id
    image_format = cdr.string()
    return image_format, cdr.sequence()


def _metadata(message: bytes) -> dict[str, str]:
    """librealsense's frame metadata: "Frame number=0;timestamp_domain=Hardware Clock;…"."""
    text = _Cdr(message).string()
    return dict(item.split("=", 1) for item in text.split(";") if "=" in item)


def _domain(text: str) -> str:
    # The SDK's enum names: "Hardware Clock" -> hardware_clock, as playback reports them.
    return text.strip().lower().replace(" ", "_")


def _connect(path: Path) -> sqlite3.Connection:
    return sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)


def _messages(connection: sqlite3.Connection, topic: str) -> sqlite3.Cursor:
    return connection.execute(
        "SELECT m.timestamp, m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
        " WHERE t.name LIKE ? ORDER BY m.id",
        (topic,),
    )


def stores_rgb_png(path: Path) -> bool:
    """Whether the `.db3` at `path` holds its colour frames as 8-bit RGB PNGs (what the
    librealsense 2.59 recorder writes), judged by the first frame."""
    if path.suffix != ".db3" or not path.is_file():
        return False
    try:
        with contextlib.closing(_connect(path)) as connection:
            first = _messages(connection, _COLOR_IMAGES).fetchone()
        if first is None:
            return False
        image_format, data = _png_payload(first[1])
    except (sqlite3.Error, ValueError, struct.error):
        return False  # the playback reader then reports what is wrong with the file
    return "png" in image_format and image_format.startswith("rgb8") and bool(png_rgb_size(data))


def read_container_color(path: Path) -> Iterator[RealSenseFrame]:
    """Every colour frame of the `.db3` at `path` in recording order, as its stored PNG
    (`RealSenseFrame.png`; `data` is None). Raises EpisodeDataError naming the file and the
    frame for a payload that is not a whole 8-bit RGB PNG or lacks its metadata."""
    with contextlib.closing(_connect(path)) as connection:
        images = _messages(connection, _COLOR_IMAGES)
        metadata = _messages(connection, _COLOR_METADATA)  # a second cursor, in lockstep
        position = 0
        for image_row in images:
            meta_row = metadata.fetchone()
            if meta_row is None or meta_row[0] != image_row[0]:
                raise _error(path, f"colour frame {position} has no metadata message")
            yield _frame(path, position, image_row[1], meta_row[1])
            position += 1
        if metadata.fetchone() is not None:
            raise _error(path, f"more colour metadata messages than the {position} frames")


def _frame(path: Path, position: int, image: bytes, metadata: bytes) -> RealSenseFrame:
    try:
        image_format, png = _png_payload(image)
        values = _metadata(metadata)
        if "png" not in image_format or png_rgb_size(png) is None:
            raise ValueError(f"stored as {image_format!r}, not an 8-bit RGB PNG")
        check_png_chunks(png)
        return RealSenseFrame(
            stream="color",
            frame_number=int(values["Frame number"]),
            timestamp_ms=float(values["timestamp"]),
            timestamp_domain=_domain(values["timestamp_domain"]),
            data=None,
            png=png,
        )
    except (ValueError, KeyError, struct.error, UnicodeDecodeError) as exc:
        raise _error(path, f"colour frame {position} is damaged: {exc}") from None
