"""Reading RealSense recordings (`.db3`; `.bag` from SDKs before 2.58) frame by frame.

Frames come from pyrealsense2's playback sensors, not its pipeline, which can lose frame 0.
Every sensor is opened before any is started, and the playback stays paused until all have
started, so no stream's first frame arrives before its sensor takes frames.
The image messages a recording holds are counted without the SDK: a `.db3` is a SQLite
rosbag2 file, and a ROS1 `.bag` lists its messages per connection in its index
(`rosbag1_index`). A frame the SDK fails to deliver (a corrupt payload ends playback early,
silently) is then an error, never a silent gap, and playback ends as soon as the last frame is
in. Frames the camera itself dropped show as gaps in `frame_number` instead.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import re
import sqlite3
import threading
import time
from collections import Counter
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion.readers.rosbag1_index import read_bag_index
from raiden_platform.errors import EpisodeDataError

logger = logging.getLogger(__name__)

STREAMS = ("color", "depth")
COUNTED_SUFFIXES = (".db3", ".bag")  # the containers whose frames `count_container_frames` counts
_END_GRACE_S = 1.0
# e.g. /device_0/sensor_1/Color_0/image/data/compressed or …/Depth_0/image/data/compressedDepth;
# a stream's …/Color_0/info topic exists even when it recorded no image.
_STREAM_TOPIC = re.compile(
    r"^/device_\d+/sensor_\d+/([A-Za-z]+)_\d+/(?:(image/data(?:/compressed\w*)?)|info)$"
)


def _unreadable(path: Path, message: str) -> EpisodeDataError:
    return EpisodeDataError(f"{path}: {message}", path=str(path))


@dataclass(frozen=True, slots=True)
class RealSenseFrame:
    """One frame of one stream, as recorded. Colour is H x W x 3 RGB (uint8); depth is H x W
    (uint16) in units of `depth_units` metres."""

    stream: str  # "color" or "depth"
    frame_number: int
    timestamp_ms: float
    timestamp_domain: str  # "hardware_clock", "system_time" or "global_time"
    data: npt.NDArray[np.uint8] | npt.NDArray[np.uint16] | None  # None: only `png` is held
    depth_units: float | None = None
    png: bytes | None = None  # the frame as the container stores it (`rosbag_frames`)


def _db3_topic_counts(path: Path) -> list[tuple[str, int]]:
    try:
        uri = f"{path.resolve().as_uri()}?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as connection:
            rows: list[tuple[str, int]] = connection.execute(
                "SELECT topics.name, COUNT(messages.id) FROM topics"
                " LEFT JOIN messages ON messages.topic_id = topics.id GROUP BY topics.id"
            ).fetchall()
    except sqlite3.Error as exc:
        raise _unreadable(path, f"not a readable rosbag2 file ({exc})") from exc
    return rows


def count_container_frames(path: Path) -> dict[str, int]:
    """Image messages per stream ("color", "depth", …) stored in a `.db3` recording (its
    SQLite tables) or a ROS1 `.bag` (its index, which a bag that is unindexed or truncated
    lacks: EpisodeDataError)."""
    if path.suffix not in COUNTED_SUFFIXES:
        raise _unreadable(path, "only .db3 (rosbag2 SQLite) and .bag (ROS1) can be counted")
    if not path.is_file():
        raise _unreadable(path, "no such file")
    if path.suffix == ".db3":
        rows = _db3_topic_counts(path)
    else:
        rows = list(read_bag_index(path).topic_counts().items())
    counts: Counter[str] = Counter()
    for topic, count in rows:
        match = _STREAM_TOPIC.match(topic)
        if match:
            counts[match.group(1).lower()] += count if match.group(2) else 0
    return dict(sorted(counts.items()))


def _pixels(stream: str, pixel_format: str, data: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """Our layout from the SDK's: RGB for colour, uint16 for depth. Always a copy: a view
    would keep the SDK's frame alive, and once its frame pool is exhausted playback drops
    frames."""
    if stream == "depth" and pixel_format == "z16":
        return np.array(data, dtype=np.uint16, order="C")
    if stream == "color" and pixel_format in ("rgb8", "rgba8"):
        return np.array(data[..., :3], order="C")
    if stream == "color" and pixel_format in ("bgr8", "bgra8"):
        return np.array(data[..., 2::-1], order="C")
    raise ValueError(f"unsupported {stream} format {pixel_format}")


def _frame(sdk_frame: Any) -> RealSenseFrame | None:
    stream = sdk_frame.profile.stream_type().name
    if stream not in STREAMS:
        return None
    pixel_format = sdk_frame.profile.format().name
    data = _pixels(stream, pixel_format, np.asanyarray(sdk_frame.get_data()))
    units = None
    if stream == "depth":
        # Stored as float32; report the decimal it was set from (0.001, not 0.0010000000475).
        units = float(str(np.float32(sdk_frame.as_depth_frame().get_units())))
    return RealSenseFrame(
        stream=stream,
        frame_number=int(sdk_frame.get_frame_number()),
        timestamp_ms=float(sdk_frame.get_timestamp()),
        timestamp_domain=sdk_frame.get_frame_timestamp_domain().name,
        data=data,
        depth_units=units,
    )


class _Playback:
    """The SDK side: a playback device whose sensors hand frames to a bounded queue. The
    callback blocks while the queue is full, which paces non-real-time playback to the
    reader (a full `rs.frame_queue` instead deadlocks it)."""

    def __init__(self, rs: Any, path: Path, queue_size: int, streams: tuple[str, ...]) -> None:
        self.frames: queue.Queue[RealSenseFrame] = queue.Queue(maxsize=queue_size)
        self.error: BaseException | None = None
        self.lost_on_close = 0
        self._closing = threading.Event()
        self._rs = rs
        self._context = rs.context()
        self.device = self._context.load_device(str(path)).as_playback()
        self.device.set_real_time(False)
        # Only the sensors of the wanted streams: a sensor left closed decodes nothing.
        self.sensors = [
            sensor
            for sensor in self.device.query_sensors()
            if any(p.stream_type().name in streams for p in sensor.get_stream_profiles())
        ]
        self._opened: list[Any] = []
        self._started: list[Any] = []

    def start(self) -> None:
        # Paused while the sensors start: playback reads on as soon as the last sensor
        # signals its start, before that sensor accepts frames, so a busy host could lose
        # that stream's first frame (librealsense playback_sensor::start).
        self.device.pause()
        for sensor in self.sensors:
            sensor.open(sensor.get_stream_profiles())
            self._opened.append(sensor)
        for sensor in self.sensors:
            sensor.start(self._on_frame)
            self._started.append(sensor)
        self.device.resume()

    def is_stopped(self) -> bool:
        return bool(self.device.current_status() == self._rs.playback_status.stopped)

    def _on_frame(self, sdk_frame: Any) -> None:
        try:
            frame = _frame(sdk_frame)
        except Exception as exc:  # an SDK thread: hand the error to the reader
            self.error = exc
            return
        while frame is not None and not self._closing.is_set():
            try:
                self.frames.put(frame, timeout=0.05)
                return
            except queue.Full:
                continue
        if frame is not None:
            self.lost_on_close += 1

    def close(self) -> None:
        """Stop and release everything; the frames are already out, so SDK errors here are
        only logged."""
        self._closing.set()
        try:
            for sensor in self._started:
                sensor.stop()
            for sensor in self._opened:
                sensor.close()
        except RuntimeError as exc:
            logger.warning("closing the playback of %s: %s", self.device.file_name(), exc)
        self._started.clear()
        self._opened.clear()
        self.sensors.clear()
        self.device = None


def read_realsense_frames(
    path: Path,
    *,
    streams: tuple[str, ...] = STREAMS,
    stall_timeout_s: float = 10.0,
    queue_size: int = 16,
) -> Generator[RealSenseFrame, None, None]:
    """Every frame of `streams` in the recording at `path`, in playback order. For a
    `.db3` or `.bag`, raises EpisodeDataError at the end unless exactly the frames it holds
    came back; a playback that delivers nothing for `stall_timeout_s` raises too."""
    import pyrealsense2 as rs  # the vendor SDK loads only when a recording is read

    if not path.is_file():
        raise _unreadable(path, "no such file")
    expected = count_container_frames(path) if path.suffix in COUNTED_SUFFIXES else None
    try:
        playback = _Playback(rs, path, queue_size, streams)
    except RuntimeError as exc:
        raise _unreadable(path, f"the RealSense SDK cannot play it: {exc}") from exc
    try:
        playback.start()
    except RuntimeError as exc:
        playback.close()
        raise _unreadable(path, f"the RealSense SDK cannot play it: {exc}") from exc
    delivered: Counter[str] = Counter()
    numbers: dict[str, tuple[int, int]] = {}  # first and last frame number per stream
    try:
        last_frame_at = time.monotonic()
        while True:
            try:
                frame = playback.frames.get(timeout=0.05)
            except queue.Empty:
                if playback.error is not None:
                    raise _unreadable(path, f"bad frame: {playback.error}") from None
                quiet_s = time.monotonic() - last_frame_at
                # The end: a stopped playback that delivered all the file holds, or (a file
                # the SDK gives up on) whose callbacks went quiet.
                complete = expected is not None and all(
                    delivered[s] >= expected.get(s, 0) for s in streams
                )
                if playback.is_stopped() and (complete or quiet_s > _END_GRACE_S):
                    break
                if quiet_s > stall_timeout_s:
                    raise _unreadable(
                        path, f"playback stalled: no frame for {stall_timeout_s:.0f} s"
                    ) from None
                continue
            delivered[frame.stream] += 1
            first = numbers.get(frame.stream, (frame.frame_number,))[0]
            numbers[frame.stream] = (first, frame.frame_number)
            yield frame
            last_frame_at = time.monotonic()  # the caller's time with a frame is not quiet
    finally:
        playback.close()
    if playback.lost_on_close:
        raise _unreadable(path, f"{playback.lost_on_close} frames lost at the end")
    if expected is not None and any(delivered[s] != expected.get(s, 0) for s in streams):
        found = ", ".join(
            f"{delivered[s]} of {expected.get(s, 0)} {s} (numbers {numbers.get(s)})"
            for s in streams
        )
        raise _unreadable(path, f"the SDK delivered {found} frames in the file")
    logger.debug("read %s: %s", path, dict(delivered))
