"""Frames of a `.db3` RealSense recording read from the container, still as PNG.

librealsense's rosbag2 recorder stores every frame as a lossless PNG, next to a
`std_msgs/String` metadata message holding its frame number, timestamp, timestamp domain
(and depth units):

- colour: `sensor_msgs/CompressedImage`, format "rgb8; png compressed bgr8", a PNG of the
  true RGB image. It already is a valid output file: writing it as is saves a decode and an
  encode, which is over half the CPU a frame pair costs (about 15 ms at 640x480 here);
- depth: format "16UC1; compressedDepth png", a 12-byte compressedDepth header and a 16-bit
  grey PNG of the raw depth. `cv2.imdecode` reads it in about 70 % of the CPU the SDK's
  playback takes for the same frame (it also spares the playback thread's copies); where
  depth is registered to colour in 1 mm units it too is the output as stored.

Every payload has its chunk CRCs checked, so bytes damaged after the recorder wrote them are
an error naming the file and frame, never a copied file (a CRC cannot vouch for data the
encoder itself got wrong; only decoding can, and that is what keeping saves). Timestamps must
not go back within a stream, which the merge of the streams relies on. The values are those
the SDK's playback reports for the same frames (tests compare them).
"""

from __future__ import annotations

import contextlib
import sqlite3
import struct
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

from raiden_platform.conversion.readers.realsense_reader import RealSenseFrame
from raiden_platform.conversion.writers import check_png_chunks, png_rgb_size
from raiden_platform.errors import EpisodeDataError

_CDR_HEADER = 4  # encapsulation kind + options, before the message's fields
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COMPRESSED_DEPTH_HEADER = 12  # compressedDepth's config: format enum + two quantisation floats


@dataclass(frozen=True, slots=True)
class _Stream:
    images: str  # topic patterns (SQL LIKE) of the image and the metadata messages
    metadata: str
    formats: tuple[str, ...]  # `CompressedImage.format` values whose payload we can take


_STREAMS = {
    "color": _Stream(
        "/device_%/sensor_%/Color_0/image/data/compressed",
        "/device_%/sensor_%/Color_0/image/metadata",
        ("rgb8; png compressed bgr8",),
    ),
    "depth": _Stream(
        "/device_%/sensor_%/Depth_0/image/data/compressedDepth",
        "/device_%/sensor_%/Depth_0/image/metadata",
        ("16UC1; compressedDepth png", "16UC1; compressedDepth"),
    ),
}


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


def _payload(stream: str, message: bytes) -> bytes:
    """The PNG in a CDR `sensor_msgs/CompressedImage` of `stream`; ValueError if it holds
    anything else."""
    cdr = _Cdr(message)
    cdr.skip(8)  # header.stamp: sec, nanosec
    cdr.string()  # header.frame_id
    image_format = cdr.string()
    data = cdr.sequence()
    if image_format not in _STREAMS[stream].formats:
        raise ValueError(f"stored as {image_format!r}")
    if stream == "depth":
        data = data[_COMPRESSED_DEPTH_HEADER:]
        if not data.startswith(_PNG_SIGNATURE):
            raise ValueError("the compressedDepth payload is not a PNG")
    elif png_rgb_size(data) is None:
        raise ValueError("not an 8-bit RGB PNG")
    return data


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


def png_streams(path: Path) -> set[str]:
    """The streams ("color", "depth") the `.db3` at `path` stores as PNGs this module can
    take (what the librealsense 2.59 recorder writes), judged by each stream's first frame."""
    if path.suffix != ".db3" or not path.is_file():
        return set()
    found = set()
    try:
        with contextlib.closing(_connect(path)) as connection:
            for stream, topics in _STREAMS.items():
                first = _messages(connection, topics.images).fetchone()
                if first is not None:
                    _payload(stream, first[1])
                    found.add(stream)
    except (sqlite3.Error, ValueError, struct.error):
        return set()  # the SDK's playback then reads it, or says what is wrong with it
    return found


def read_container_frames(path: Path, stream: str) -> Generator[RealSenseFrame, None, None]:
    """Every frame of `stream` in the `.db3` at `path`, in recording order, as its stored PNG
    (`RealSenseFrame.png`; `data` is None). Raises EpisodeDataError naming the file and the
    frame for a payload that is not a whole PNG of the expected kind or lacks metadata."""
    topics = _STREAMS[stream]
    position, last_ms = 0, float("-inf")
    try:
        with contextlib.closing(_connect(path)) as connection:
            images = _messages(connection, topics.images)
            metadata = _messages(connection, topics.metadata)  # a second cursor, in lockstep
            for image_row in images:
                meta_row = metadata.fetchone()
                if meta_row is None or meta_row[0] != image_row[0]:
                    raise _error(path, f"{stream} frame {position} has no metadata message")
                frame = _frame(path, stream, position, image_row[1], meta_row[1])
                if frame.timestamp_ms < last_ms:
                    raise _error(path, f"{stream} frame {position}: its timestamp goes back "
                                       f"from {last_ms} to {frame.timestamp_ms} ms")  # fmt: skip
                last_ms = frame.timestamp_ms
                yield frame
                position += 1
            if metadata.fetchone() is not None:
                raise _error(path, f"more {stream} metadata messages than the {position} frames")
    except sqlite3.Error as exc:  # a damaged page deep in the file shows only when read
        raise _error(
            path, f"{stream} frame {position}: the container is unreadable ({exc})"
        ) from exc


def _frame(path: Path, stream: str, position: int, image: bytes, metadata: bytes) -> RealSenseFrame:
    try:
        png = _payload(stream, image)
        values = _metadata(metadata)
        check_png_chunks(png)  # either may be written out as stored
        units = values.get("depth_units")
        return RealSenseFrame(
            stream=stream,
            frame_number=int(values["Frame number"]),
            timestamp_ms=float(values["timestamp"]),
            timestamp_domain=_domain(values["timestamp_domain"]),
            data=None,
            depth_units=float(units) if units is not None and stream == "depth" else None,
            png=png,
        )
    except (ValueError, KeyError, struct.error, UnicodeDecodeError) as exc:
        raise _error(path, f"{stream} frame {position} is damaged: {exc}") from None
