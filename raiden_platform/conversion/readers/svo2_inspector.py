"""SVO2 container inspector: frames, timestamps and integrity of a ZED recording without the SDK.

An SVO2 file is an MCAP container (`/work/shared/reference/svo2-container-format.md`: § are its
sections, [C]/[L]/[U] its confirmed/likely/uncertain marks). Every record is read once, in file
order: frame footers live inside the video messages, so a full read is needed even when the
summary exists (which then cross-checks the counts). Timestamps are checked in file (= frame)
order, never in log-time order, which would hide a clock stepping back. Findings are values;
only a file that cannot be read at all raises `EpisodeDataError`.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import re
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np
import numpy.typing as npt
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Chunk, Footer, Header, Message, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

from raiden_platform.errors import EpisodeDataError

logger = logging.getLogger(__name__)

Int64Array = npt.NDArray[np.int64]
_Parsed = TypeVar("_Parsed")

MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
STEREOLABS_LIBRARY: Final = "libmcap stereolabs"  # the MCAP header's library string (§1)
VIDEO_TOPIC: Final = re.compile(r"Camera_SN(\d+)/side_by_side")
CAMERA_TOPIC: Final = re.compile(r"Camera_SN\d+/.+")
GAP_PERIODS: Final = 1.5  # a frame interval longer than this many nominal periods is a gap
_PREFIX: Final = struct.Struct("<II")  # total_size (= bytes after this field), payload_size
# The 56-byte frame footer (§5a) as OS2's struct lays it out. Status per field: width, height,
# timestamp and payload_size [C], but the timestamp's unit is [U] (epoch ns is about 1.7e18,
# epoch ms 1.7e12); frame_type (3 = keyframe, 0 = other) and last_keyframe_index [L]; every
# `guess_` field is [U].
FOOTER_DTYPE: Final = np.dtype(
    [
        ("width", "<u4"), ("height", "<u4"), ("guess_magic", "<u4"), ("guess_0x0c", "<i4"),
        ("guess_0x10", "<i4"), ("guess_0x14", "<i4"), ("timestamp", "<u8"),
        ("payload_size", "<u4"), ("frame_type", "<i4"), ("last_keyframe_index", "<i4"),
        ("guess_frame_id", "<u4"), ("guess_keyframe_tag", "<i4"), ("padding", "V4"),
    ]
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class Svo2Header:
    """The `svo_header` message (§3, §4): only the fields the reference confirms."""

    serial_number: int  # [C], matches the topic names
    width_px: int  # [C] field, [U] meaning: per eye (NES) or side by side (OS2 docs)
    height_px: int  # [C]
    fps: int  # [C]
    zed_sdk_version: str | None  # [C]
    format_version: str | None  # the SVO2 format version, e.g. "2.0.5" [L]
    imu_frequency_hz: float | None  # [C]


@dataclass(frozen=True, slots=True)
class FrameTiming:
    """Findings on frame times, in file (= frame) order."""

    nominal_period_ns: int | None  # from the svo_header fps, else the median interval
    backwards_at: tuple[int, ...] = ()  # frames stamped earlier than the frame before
    duplicate_count: int = 0
    first_duplicate_at: int | None = None
    gap_count: int = 0  # intervals longer than GAP_PERIODS nominal periods
    largest_interval_ns: int = 0
    largest_interval_at: int | None = None  # the frame after the largest interval
    dropped_frames_estimate: int = 0

    @property
    def problems(self) -> list[str]:
        found = []
        if self.backwards_at:
            more = f" and {len(self.backwards_at) - 1} more" if len(self.backwards_at) > 1 else ""
            found.append(f"timestamps go backwards at frame {self.backwards_at[0]}{more}")
        if self.duplicate_count:
            found.append(f"{self.duplicate_count} duplicate timestamps "
                         f"(first at frame {self.first_duplicate_at})")  # fmt: skip
        if self.gap_count:
            found.append(f"{self.gap_count} gaps over {GAP_PERIODS} frame periods (largest "
                         f"{self.largest_interval_ns / 1e6:.1f} ms, before frame "
                         f"{self.largest_interval_at}): about {self.dropped_frames_estimate} "
                         "frames dropped")  # fmt: skip
        return found


@dataclass(frozen=True, slots=True, eq=False)
class Svo2Report:
    """Everything `inspect_svo2` found; `problems` says what is wrong, in words (empty: healthy)."""

    path: Path
    size_bytes: int
    magic_ok: bool
    problems: list[str]
    library: str | None = None  # None: the first record is not an MCAP Header
    profile: str | None = None
    has_summary: bool = False
    truncated: bool = False  # the records end before the MCAP Footer (crash, copy cut short)
    message_counts: dict[str, int] = field(default_factory=dict)  # per topic, as read
    camera_channels: tuple[str, ...] = ()
    video_topic: str | None = None
    video_encoding: str | None = None
    header: Svo2Header | None = None
    frame_log_times_ns: Int64Array = field(default_factory=lambda: np.zeros(0, np.int64))
    frame_sizes_bytes: Int64Array = field(default_factory=lambda: np.zeros(0, np.int64))
    # One FOOTER_DTYPE row per frame; None unless every frame has the prefix + footer layout.
    footers: npt.NDArray[np.void] | None = None
    timing: FrameTiming = field(default_factory=lambda: FrameTiming(None))
    svo_footer_times: Int64Array | None = None  # svo_footer's list for the video topic (§8)

    @property
    def frame_count(self) -> int:
        return len(self.frame_log_times_ns)


def inspect_svo2(path: Path) -> Svo2Report:
    """Inspect an SVO2 file's container. Raises `EpisodeDataError` if it cannot be read at all."""
    path, scan = Path(path), _Scan()
    try:
        with _ExactReader(io.FileIO(path, "r")) as file:
            if not scan.read(file):
                return Svo2Report(path, file.size, False, ["not an MCAP file (bad magic)"])
    except OSError as exc:
        message = f"{path}: cannot read SVO2 file: {exc.strerror or exc}"
        raise EpisodeDataError(message, path=str(path)) from exc
    report = scan.report(path, file.size)
    logger.info("inspected %s: %d frames, %d problems", path, report.frame_count,
                len(report.problems))  # fmt: skip
    return report


class _ExactReader(io.BufferedReader):
    """A file whose reads past its end raise `EndOfFile` before reading or allocating anything,
    so a record cut short by a crash, or a corrupt length, is never parsed as whole."""

    def __init__(self, raw: io.FileIO) -> None:
        super().__init__(raw, buffer_size=1 << 20)
        self.size = raw.seek(0, io.SEEK_END)
        raw.seek(0)

    def read(self, size: int | None = -1, /) -> bytes:
        if size is not None and size > self.size - self.tell():
            raise EndOfFile(f"{size} bytes wanted at byte {self.tell()}; the file ends first")
        return super().read(size)


class _VideoFrames:
    """Per-frame facts of one video channel; payloads are not kept."""

    def __init__(self) -> None:
        self.log_times: list[int] = []
        self.sizes: list[int] = []
        self.footers: list[bytes] = []
        self.without_footer = 0

    def add(self, message: Message) -> None:
        data, footer_start = message.data, len(message.data) - FOOTER_DTYPE.itemsize
        self.log_times.append(message.log_time)
        self.sizes.append(len(data))
        expected = (len(data) - 4, footer_start - _PREFIX.size)  # §5a: sizes, payload, footer
        if footer_start >= _PREFIX.size and _PREFIX.unpack_from(data) == expected:
            self.footers.append(data[footer_start:])
        else:
            self.without_footer += 1

    def footer_rows(self) -> npt.NDArray[np.void] | None:
        return None if self.without_footer else np.frombuffer(b"".join(self.footers), FOOTER_DTYPE)

    def problems(self, footers: npt.NDArray[np.void] | None) -> list[str]:
        found, n = [], len(self.sizes)
        if n == 0:
            found.append("no video frames")
        if 0 < self.without_footer < n:
            found.append(f"{self.without_footer} of {n} video frames lack the 8-byte prefix and "
                         "56-byte footer the others have")  # fmt: skip
        payloads = np.add(self.sizes, -64)  # §5a: the footer repeats the prefix's payload size
        if footers is not None and (bad := int(np.sum(footers["payload_size"] != payloads))):
            found.append(f"{bad} frame footers disagree with their prefix on the payload size")
        return found


class _Scan:
    """One pass over the records, in file order; `report` turns what it saw into findings."""

    def __init__(self) -> None:
        self.header: Header | None = None
        self.channels: dict[int, Channel] = {}
        self.counts: Counter[str] = Counter()
        self.video: dict[int, _VideoFrames] = {}
        self.json: dict[str, bytes] = {}  # the first svo_header and svo_footer payloads
        self.statistics: Statistics | None = None
        self.footer: Footer | None = None
        self.problems: list[str] = []  # damaged chunks, found while reading
        self.undeclared = 0
        self.error: str | None = None  # why the scan stopped before the footer

    def read(self, file: _ExactReader) -> bool:
        """Read every record; False if the file does not start with the MCAP magic."""
        if file.read(min(len(MCAP_MAGIC), file.size)) != MCAP_MAGIC:
            return False
        reader = StreamReader(file, skip_magic=True, emit_chunks=True, record_size_limit=file.size)
        records = iter(reader.records)
        while True:
            offset = file.tell()
            try:
                record = next(records)
            except StopIteration:
                return True
            except (McapError, struct.error, ValueError) as exc:  # a cut, or garbage, not a record
                self.error = self._stop_reason(exc, offset, file.size)
                return True
            for inner in self._open(record, offset) if isinstance(record, Chunk) else [record]:
                self._take(inner)

    def _stop_reason(self, exc: Exception, offset: int, size: int) -> str:
        if self.footer is not None:
            return "the closing MCAP magic after the footer is missing or damaged"
        if offset == size:
            return f"the file ends at byte {size}, between two records"
        if isinstance(exc, EndOfFile | RecordLengthLimitExceeded):
            return f"the record at byte {offset} is cut short"
        return f"unreadable record at byte {offset}: {exc}"

    def _open(self, chunk: Chunk, offset: int) -> list[Any]:
        try:
            return list(breakup_chunk(chunk, validate_crc=True))
        except Exception as exc:  # a CRC mismatch, or decompressors' own types: a bad chunk is data
            self.problems.append(f"the chunk at byte {offset} is damaged: {exc}")
        return []

    def _take(self, record: Any) -> None:
        if isinstance(record, Message):
            if (channel := self.channels.get(record.channel_id)) is None:
                self.undeclared += 1
                return
            self.counts[channel.topic] += 1
            if record.channel_id in self.video:
                self.video[record.channel_id].add(record)
            elif channel.topic in ("svo_header", "svo_footer"):
                self.json.setdefault(channel.topic, record.data)
        elif isinstance(record, Channel):
            self.channels[record.id] = record  # summary repeats of a channel are identical
            if VIDEO_TOPIC.fullmatch(record.topic):
                self.video.setdefault(record.id, _VideoFrames())
        elif isinstance(record, Header):
            self.header = self.header or record
        elif isinstance(record, Statistics):
            self.statistics = record
        elif isinstance(record, Footer):
            self.footer = record

    def report(self, path: Path, size: int) -> Svo2Report:
        problems = self._container_problems()
        header = self._parse("svo_header", _parse_svo_header, problems)
        if header is None and "svo_header" not in self.json:
            problems.append("svo_header: missing")
        # The header's camera if it has a video channel, else the first video channel.
        wanted = f"Camera_SN{header.serial_number}/side_by_side" if header else None
        ids = sorted(self.video, key=lambda cid: self.channels[cid].topic != wanted)
        video = self.channels[ids[0]] if ids else None
        frames = self.video[ids[0]] if ids else _VideoFrames()
        # MCAP times are u64; one past int64 is corrupt and wraps negative: a step back.
        times = np.asarray(frames.log_times, np.uint64).astype(np.int64)
        sizes, footers = np.asarray(frames.sizes, np.int64), frames.footer_rows()
        timing = analyse_timing(times, header.fps if header else 0)
        listed = None
        if video is None:
            problems.append("no Camera_SN<serial>/side_by_side channel (no ZED video)")
        else:
            if len(ids) > 1:
                problems.append(f"{len(ids)} video channels; inspected {video.topic}")
            if header and video.topic != wanted:
                problems.append(f"svo_header names camera {header.serial_number}, the video "
                                f"channel is {video.topic}")  # fmt: skip
            problems += frames.problems(footers)
            topic = video.topic
            listed = self._parse("svo_footer", lambda d: _parse_svo_footer(d, topic), problems)
            if listed is not None and len(listed) != len(times):
                problems.append(f"svo_footer lists {len(listed)} frames; {len(times)} were read")
            elif "svo_footer" not in self.json and self.footer is not None and len(times):
                problems.append("svo_footer: missing, so the recording was not closed cleanly")
            problems += timing.problems
        topics = {c.topic for c in self.channels.values()}
        return Svo2Report(
            path, size, magic_ok=True, problems=problems,
            library=self.header.library if self.header else None,
            profile=self.header.profile if self.header else None,
            has_summary=self.footer is not None and self.footer.summary_start != 0,
            truncated=self.footer is None, message_counts=dict(self.counts),
            camera_channels=tuple(sorted(t for t in topics if CAMERA_TOPIC.fullmatch(t))),
            video_topic=video.topic if video else None,
            video_encoding=video.message_encoding if video else None, header=header,
            frame_log_times_ns=times, frame_sizes_bytes=sizes, footers=footers, timing=timing,
            svo_footer_times=listed,
        )  # fmt: skip

    def _parse(
        self, topic: str, parse: Callable[[bytes], _Parsed], problems: list[str]
    ) -> _Parsed | None:
        if topic not in self.json:
            return None
        try:
            return parse(self.json[topic])
        except ValueError as exc:  # bad JSON, base64 or layout: a finding, not a crash
            problems.append(f"{topic}: {exc}")
            return None

    def _container_problems(self) -> list[str]:
        found, library = [], self.header.library if self.header else None
        frames = sum(len(v.log_times) for v in self.video.values())
        if library is None:
            found.append("the first record is not an MCAP header")
        elif not library.startswith(STEREOLABS_LIBRARY):
            found.append(f"written by {library!r}, not the ZED SDK ({STEREOLABS_LIBRARY!r})")
        if self.footer is None:
            found.append(f"no summary section: file was not finalised (crash?) and is cut short "
                         f"({self.error}); {frames} frames readable")  # fmt: skip
        elif self.error:
            found.append(f"damaged end of file: {self.error}")
        elif self.footer.summary_start == 0:
            found.append(f"no summary section: file was not finalised; {frames} frames readable")
        if self.undeclared:
            found.append(f"{self.undeclared} messages name a channel that was never declared")
        summary_counts = self.statistics.channel_message_counts if self.statistics else {}
        for cid, count in summary_counts.items():
            topic = self.channels[cid].topic if cid in self.channels else f"channel {cid}"
            if count != (read := self.counts[topic]):
                found.append(f"the summary counts {count} messages on {topic}; {read} were read")
        return found + self.problems


def analyse_timing(times_ns: Int64Array, fps: float) -> FrameTiming:
    """Monotonicity, duplicates and gaps of frame times; `fps` 0 estimates the period."""
    intervals = np.diff(times_ns)
    _, first_seen = np.unique(times_ns, return_index=True)
    repeated = np.ones(len(times_ns), bool)
    repeated[first_seen] = False
    duplicates = int(np.count_nonzero(repeated))
    first_duplicate = int(np.argmax(repeated)) if duplicates else None
    rising = intervals[intervals > 0]
    period = round(1e9 / fps) if fps > 0 else int(np.median(rising)) if len(rising) else None
    gaps = intervals[intervals > GAP_PERIODS * period] if period else intervals[:0]
    largest = int(np.argmax(intervals)) if len(intervals) else None
    return FrameTiming(
        nominal_period_ns=period,
        backwards_at=tuple(int(i) + 1 for i in np.flatnonzero(intervals < 0)),
        duplicate_count=duplicates, first_duplicate_at=first_duplicate, gap_count=len(gaps),
        largest_interval_ns=int(intervals[largest]) if largest is not None else 0,
        largest_interval_at=None if largest is None else largest + 1,
        dropped_frames_estimate=int(np.sum(np.round(gaps / period) - 1)) if period else 0,
    )  # fmt: skip


def _parse_svo_header(data: bytes) -> Svo2Header:
    obj = json.loads(data)
    encoded = obj.get("header") if isinstance(obj, dict) else None
    if not isinstance(encoded, str):
        raise ValueError("no base64 'header' field")
    binary = base64.b64decode(encoded, validate=True)
    if len(binary) != 128:  # §4
        raise ValueError(f"the binary header has {len(binary)} bytes, not 128")
    width, height, serial, fps = struct.unpack_from("<4I", binary)
    # The capitalised keys have two sources; OS2's code uses lower-case ones (§3): try both.
    sdk = obj.get("ZED_SDK_version", obj.get("zed_sdk_version"))
    imu = obj.get("IMU_frequency", obj.get("imu_frequency_hz"))
    version = obj.get("version")
    return Svo2Header(
        serial_number=serial, width_px=width, height_px=height, fps=fps,
        zed_sdk_version=sdk if isinstance(sdk, str) else None,
        format_version=version if isinstance(version, str) else None,
        imu_frequency_hz=float(imu) if isinstance(imu, int | float) else None,
    )  # fmt: skip


def _parse_svo_footer(data: bytes, topic: str) -> Int64Array:
    obj = json.loads(data)
    value = obj.get(topic) if isinstance(obj, dict) else None
    # §8 has it both ways: a JSON list of integers, or base64 of little-endian u64s.
    if isinstance(value, list) and all(isinstance(v, int) for v in value):
        return np.asarray(value, np.uint64).astype(np.int64)
    if isinstance(value, str):
        raw = base64.b64decode(value, validate=True)
        if len(raw) % 8 == 0:
            return np.frombuffer(raw, "<u8").astype(np.int64)
    raise ValueError(f"no list of timestamps for {topic}")
