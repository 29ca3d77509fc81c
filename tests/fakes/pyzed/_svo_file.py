"""FAKE SVO2 files for tests (part of the fake `pyzed.sl`, NOT the ZED SDK).

`Svo2LikeWriter` writes an SVO2-LIKE MCAP file laid out after
/work/shared/reference/svo2-container-format.md: an `svo_header` JSON message, one
`Camera_SN<serial>/side_by_side` message per recorded frame (8-byte size prefix, a fake,
undecodable bitstream, the 56-byte frame footer), and an `svo_footer` JSON message. No IMU
channels. Fields the reference marks uncertain are filled with guesses and say so. Real SDK
files cannot be produced this way.

`read_svo2_like` reads such a file back for the fake's SVO playback, in file order and as
leniently as a forgiving SDK might: a file cut short plays the frames that are readable, so
readers must check completeness themselves. The fake bitstream carries the camera frame
number, so playback can redraw the picture that was recorded.
"""

from __future__ import annotations

import base64
import json
import struct
import time
import zlib
from dataclasses import dataclass, field
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

GOP = 30  # fake keyframe interval [guess]
MARKER = b"RAIDEN-FAKE"  # precedes the camera frame number (u64) in the fake bitstream
_PREFIX = struct.Struct("<II")  # total_size, payload_size
_FOOTER = struct.Struct("<IIIiiiQIiiIi4x")  # 56 bytes; offsets 0x08-0x14 and 0x30 are [U]
_TIMESTAMP_AT = 0x18


class Svo2LikeWriter:
    """Writes the SVO2-like MCAP container; see the module docstring for what is faked."""

    def __init__(
        self, path: str, serial: int, size: Any, fps: int, mode: Any, model: str = "ZED2i"
    ) -> None:
        self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115  (closed in finish())
        self._mcap = Writer(self._file, compression=CompressionType.NONE)  # NES sample: none
        # The real library string is "libmcap stereolabs"; the suffix keeps fakes recognisable.
        self._mcap.start(profile="", library="libmcap stereolabs (raiden fake pyzed.sl)")
        json_schema = self._mcap.register_schema("sl_type", "jsonschema", b"")
        self._header_ch = self._mcap.register_channel("svo_header", "json", json_schema)
        self._footer_ch = self._mcap.register_channel("svo_footer", "json", json_schema)
        self.topic = f"Camera_SN{serial}/side_by_side"
        video_schema = self._mcap.register_schema(self.topic, "zed_sdk_encoded", b"")
        self._video_ch = self._mcap.register_channel(self.topic, "zed_sdk_encoded", video_schema)
        self._size, self._mode, self._seq = size, mode, 0
        self._stamps: list[int] = []
        header = struct.pack(  # 128 bytes, 9I 12f 3I f 7I; only the first four are known
            "<9I12f3If7I",
            *(size.width, size.height, serial, fps, 0, 8, 0, 1000, 2001),
            *(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
            *(0, 0, 0, 1.0, 5, 0, 0, 0, 0, 1, 0),
        )
        self._json(self._header_ch, time.time_ns(), {
            "header": base64.b64encode(header).decode(),
            "Calib_acc": base64.b64encode(bytes(72)).decode(),
            "Calib_gyro": base64.b64encode(bytes(72)).decode(),
            "IMU_frequency": 0.0,
            "ZED_SDK_version": "0.0.0-fake",
            "version": "2.0.5",
            "fake": "tests/fakes/pyzed, not the ZED SDK",
            "fake_camera_model": model,  # the real file keeps its model somewhere unknown
        })  # fmt: skip

    def _json(self, channel: int, log_time: int, obj: dict[str, Any]) -> None:
        data = json.dumps(obj).encode()
        self._mcap.add_message(channel, log_time, data, log_time, self._seq)
        self._seq += 1

    def add_frame(self, timestamp_ns: int, number: int | None = None) -> None:
        """Append one frame; `number` is the camera's frame counter (default: its index)."""
        index = len(self._stamps)
        key = index % GOP == 0
        last_key = index - index % GOP
        # A fake access unit: Annex-B start code, a NAL header of the right type, a marker.
        nal = {
            "H264": b"\x65" if key else b"\x41",
            "H265": b"\x26\x01" if key else b"\x02\x01",
        }.get(self._mode.name, b"")
        counter = index if number is None else number
        payload = b"\x00\x00\x00\x01" + nal + MARKER + struct.pack("<Q", counter)
        footer = _FOOTER.pack(
            *(2 * self._size.width, self._size.height, 0x5C002C00, 1, 2, -1),
            *(timestamp_ns, len(payload), 3 if key else 0, last_key, index),
            zlib.crc32(struct.pack("<I", last_key)) & 0x7FFFFFFF,
        )
        prefix = _PREFIX.pack(4 + len(payload) + len(footer), len(payload))
        self._mcap.add_message(
            self._video_ch, timestamp_ns, prefix + payload + footer, timestamp_ns, self._seq
        )
        self._seq += 1
        self._stamps.append(timestamp_ns)

    def finish(self) -> None:
        end = max([time.time_ns(), *self._stamps])
        self._json(self._footer_ch, end, {self.topic: self._stamps})  # plain list of ns
        self._mcap.finish()
        self._file.close()


class InvalidSvoFile(Exception):
    """The fake SDK cannot play this file (open() answers INVALID_SVO_FILE)."""


@dataclass(frozen=True)
class RecordedFrame:
    timestamp_ns: int
    number: int  # the camera frame counter drawn into the picture


@dataclass
class RecordedSvo:
    serial: int
    width: int  # per eye
    height: int
    fps: int
    model: str
    frames: list[RecordedFrame] = field(default_factory=list)


def read_svo2_like(path: str) -> RecordedSvo:
    """The header and the frames of an SVO2-like file, in file order; see the module docstring."""
    header: dict[str, Any] | None = None
    channels: dict[int, str] = {}
    video_topic = ""
    frames: list[RecordedFrame] = []
    try:
        with open(path, "rb") as file:
            try:
                for record in StreamReader(file).records:
                    if isinstance(record, Channel):
                        channels[record.id] = record.topic
                    elif isinstance(record, Message):
                        topic = channels.get(record.channel_id, "")
                        if topic == "svo_header" and header is None:
                            parsed = json.loads(record.data)
                            video_topic = f"Camera_SN{_binary_header(parsed)[2]}/side_by_side"
                            header = parsed
                        elif topic == video_topic:
                            frames.append(_frame(record, len(frames)))
            except (McapError, struct.error, ValueError, KeyError) as exc:
                if header is None:  # not even the start is readable
                    raise InvalidSvoFile(str(exc)) from exc
    except OSError as exc:
        raise InvalidSvoFile(str(exc)) from exc
    if header is None:
        raise InvalidSvoFile("no svo_header")
    width, height, serial, fps = _binary_header(header)
    model = str(header.get("fake_camera_model", "ZED2i"))
    return RecordedSvo(serial, width, height, fps, model, frames)


def _binary_header(header: dict[str, Any]) -> tuple[int, int, int, int]:
    """width, height, serial, fps: the four fields of the 128-byte header the reference confirms."""
    width, height, serial, fps = struct.unpack_from("<4I", base64.b64decode(header["header"]))
    return width, height, serial, fps


def _frame(message: Message, position: int) -> RecordedFrame:
    data = message.data
    timestamp_ns = message.log_time
    if len(data) >= _PREFIX.size + _FOOTER.size:  # the footer's own timestamp, when present
        (timestamp_ns,) = struct.unpack_from("<Q", data, len(data) - _FOOTER.size + _TIMESTAMP_AT)
    at = data.find(MARKER)
    if at < 0:  # a file from another writer: number the frames by position
        return RecordedFrame(timestamp_ns, position)
    (number,) = struct.unpack_from("<Q", data, at + len(MARKER))
    return RecordedFrame(timestamp_ns, number)
