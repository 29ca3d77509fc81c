"""RealSenseCamera: an Intel RealSense (D4xx) streaming colour and depth through its sensors,
recording with the SDK's recorder (`.db3` from SDK 2.58 on, ROS1 `.bag` before)."""

from __future__ import annotations

import contextlib
import gc
import logging
import queue
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.camera import (
    Camera,
    CameraFrame,
    ClockSample,
    Intrinsics,
    RecordingSummary,
)
from raiden_platform.devices.recording_file import prepare_recording, publish_recording
from raiden_platform.errors import CameraError, DeviceNotFoundError, DeviceTimeoutError

logger = logging.getLogger(__name__)

DB3_SINCE_SDK = (2, 58)  # 2.56 writes ROS1 .bag; the 2.58 docs require .db3
FIRST_FRAME_TIMEOUT_S = 5.0
CLOCK_WINDOW_NS = 1_000_000_000


def recording_extension_for(sdk_version: str) -> str:
    """The container the SDK's recorder writes: `.db3` (ROS2 rosbag2) or `.bag` (ROS1)."""
    match = re.match(r"(\d+)\.(\d+)", sdk_version)
    if match is None:
        raise ValueError(f"not a pyrealsense2 version: {sdk_version!r}")
    version = (int(match.group(1)), int(match.group(2)))
    return ".db3" if version >= DB3_SINCE_SDK else ".bag"


def select_device(devices: Sequence[Any], serial: str, camera: str, rs: Any) -> Any:
    """The device with `serial`, or DeviceNotFoundError listing the serials present."""
    serials = [str(d.get_info(rs.camera_info.serial_number)) for d in devices]
    if serial in serials:
        return devices[serials.index(serial)]
    present = ", ".join(serials) if serials else "none"
    raise DeviceNotFoundError(
        f"camera {camera!r}: no RealSense with serial {serial!r} is connected (present: {present})"
    )


class FrameClockSampler:
    """Host/camera clock pairs from frame arrivals. Each arrival is the capture time on the
    camera's clock plus a transfer latency on the host's; the pair with the least latency in
    each window (the smallest host - camera) is the best estimate of the offset."""

    def __init__(self, window_ns: int = CLOCK_WINDOW_NS) -> None:
        self.window_ns = window_ns
        self.samples: list[ClockSample] = []
        self._best: ClockSample | None = None
        self._window_end_ns = 0

    def observe(self, host_ns: int, camera_ns: int) -> None:
        if self._best is not None and host_ns >= self._window_end_ns:
            self.flush()
        if self._best is None:
            self._window_end_ns = host_ns + self.window_ns
        if self._best is None or host_ns - camera_ns < self._best.host_ns - self._best.camera_ns:
            self._best = ClockSample(host_ns, camera_ns)

    def flush(self) -> None:
        """Close the current window, keeping its best pair."""
        if self._best is not None:
            self.samples.append(self._best)
            self._best = None

    def offset_ns(self) -> int | None:
        """host - camera of the most recent best pair (open window included)."""
        latest = self._best or (self.samples[-1] if self.samples else None)
        return None if latest is None else latest.host_ns - latest.camera_ns


@dataclass(slots=True)
class _Recording:
    """What the frame callback counts while a recording runs."""

    path: Path
    partial: Path
    first_sample: int  # index into the clock sampler's samples
    frames: int = 0
    errors: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    last_frame_number: int | None = None
    sample_next_frame: bool = True


@dataclass(frozen=True, slots=True)
class StreamFrame:
    """One stream's frame as it arrived: camera timestamp, host arrival time, pixels (a copy)."""

    frame_number: int
    camera_ns: int
    host_ns: int
    pixels: npt.NDArray[Any]


class FramePairer:
    """Pairs each colour frame with the depth frame nearest in time (within half a period);
    the two streams come from separate sensors and arrive in either order."""

    def __init__(self, period_ns: int) -> None:
        self.tolerance_ns = period_ns // 2
        self._color: StreamFrame | None = None
        self._depth: StreamFrame | None = None

    def add(self, stream: str, frame: StreamFrame) -> list[CameraFrame]:
        """The frames completed by this arrival (a colour frame with or without depth)."""
        done: list[CameraFrame] = []
        if stream == "depth":
            self._depth = frame
        else:
            if self._color is not None:  # its depth never came
                done.append(self._emit(self._color, None))
            self._color = frame
        if self._color is not None and self._depth is not None:
            if abs(self._color.camera_ns - self._depth.camera_ns) <= self.tolerance_ns:
                done.append(self._emit(self._color, self._depth))
                self._color = self._depth = None
            elif self._depth.camera_ns < self._color.camera_ns:
                self._depth = None  # too old for this or any later colour frame
        return done

    @staticmethod
    def _emit(color: StreamFrame, depth: StreamFrame | None) -> CameraFrame:
        return CameraFrame(color.frame_number, color.camera_ns, color.host_ns, color.pixels,
                           None if depth is None else depth.pixels)  # fmt: skip


class RealSenseCamera(Camera):
    """One RealSense by serial. Timestamps stay on the camera's hardware clock (global time
    is switched off), and `clock_samples()` ties that clock to the host's."""

    def __init__(
        self,
        name: str,
        *,
        serial: str,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        queue_size: int = 4,
    ) -> None:
        try:
            import pyrealsense2 as rs  # the vendor SDK loads only when a camera is made
        except ImportError as exc:
            raise CameraError(f"camera {name!r}: pyrealsense2 is not installed", name) from exc
        self._rs = rs
        self.name, self.serial = name, serial
        self._width, self._height, self._fps = width, height, fps
        self.recording_extension = recording_extension_for(str(rs.__version__))
        self._frames: queue.Queue[CameraFrame] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._pairer = FramePairer(round(1e9 / fps))
        self._clock = FrameClockSampler()
        self._device: Any = None
        self._recorder: Any = None
        self._opened: list[Any] = []  # sensors of the device or of its recorder
        self._started: list[Any] = []
        self._intrinsics: Intrinsics | None = None
        self._recording: _Recording | None = None
        #: Frames dropped from the grab queue because nobody took them in time.
        self.queue_drops = 0

    def _error(self, what: str) -> CameraError:
        return CameraError(f"camera {self.name!r}: {what}", device=self.name)

    def _query_devices(self) -> list[Any]:
        return list(self._rs.context().query_devices())

    def open(self) -> None:
        if self._device is not None:
            return
        rs = self._rs
        try:
            device = select_device(self._query_devices(), self.serial, self.name, rs)
            self._start_streaming(device)
        except RuntimeError as exc:
            with contextlib.suppress(CameraError):
                self._stop_streaming()
            raise self._error(f"cannot open: {exc}") from exc
        self._device = device
        deadline = time.monotonic() + FIRST_FRAME_TIMEOUT_S
        while self._clock.offset_ns() is None:
            if time.monotonic() > deadline:
                self.close()
                raise DeviceTimeoutError(f"camera {self.name!r}: no frame in 5 s", self.name)
            time.sleep(0.01)
        logger.info("camera %s (RealSense %s) open", self.name, self.serial)

    def close(self) -> None:
        if self._device is None:
            return
        if self._recording is not None:
            logger.warning("camera %s closed while recording; finishing the recording", self.name)
            self.stop_recording()
        self._stop_streaming()
        self._device = self._intrinsics = None
        gc.collect()

    def _profiles(self, device: Any) -> list[tuple[Any, list[Any]]]:
        rs = self._rs
        wanted = {rs.stream.color: rs.format.rgb8, rs.stream.depth: rs.format.z16}
        chosen: list[tuple[Any, list[Any]]] = []
        for sensor in device.query_sensors():
            picked = []
            for profile in sensor.get_stream_profiles():
                kind = profile.stream_type()
                if wanted.get(kind) != profile.format() or profile.fps() != self._fps:
                    continue
                video = profile.as_video_stream_profile()
                if (video.width(), video.height()) == (self._width, self._height):
                    picked.append(profile)
                    del wanted[kind]
            if picked:
                chosen.append((sensor, picked))
        if wanted:
            streams = ", ".join(str(kind.name) for kind in wanted)
            raise self._error(f"no {self._width}x{self._height}@{self._fps} {streams} stream")
        return chosen

    def _start_streaming(self, device: Any) -> None:
        """Open every chosen sensor, then start them all (a sensor started alone would
        deliver frames before its partner is ready)."""
        rs = self._rs
        chosen = self._profiles(device)
        for sensor, profiles in chosen:
            # Keep hardware timestamps: the host offset is fitted from frames instead.
            if sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 0)
            sensor.open(profiles)
            self._opened.append(sensor)
            for profile in profiles:
                if profile.stream_type() == rs.stream.color:
                    self._intrinsics = _intrinsics(profile.as_video_stream_profile())
        for sensor, _ in chosen:
            sensor.start(self._on_frame)
            self._started.append(sensor)

    def _stop_streaming(self) -> None:
        started, opened = self._started, self._opened
        self._started, self._opened = [], []
        try:
            for sensor in started:
                sensor.stop()
            for sensor in opened:
                sensor.close()
        except RuntimeError as exc:
            raise self._error(f"cannot stop streaming: {exc}") from exc

    def _on_frame(self, sdk_frame: Any) -> None:
        """On the SDK's thread: copy out, pair, sample the clock, offer to grab()."""
        host_ns = time.time_ns()
        try:
            stream = sdk_frame.profile.stream_type().name
            camera_ns = round(sdk_frame.get_timestamp() * 1e6)
            pixels = np.array(np.asanyarray(sdk_frame.get_data()))
            pending = StreamFrame(int(sdk_frame.get_frame_number()), camera_ns, host_ns, pixels)
            with self._lock:
                if stream == "color":
                    self._count_color(pending)
                done = self._pairer.add(stream, pending)
        except Exception:  # an SDK thread: count it, never raise into the SDK
            with self._lock:
                if self._recording is not None:
                    self._recording.errors += 1
            logger.exception("camera %s: bad frame", self.name)
            return
        for frame in done:
            while True:
                try:
                    self._frames.put_nowait(frame)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self._frames.get_nowait()
                        self.queue_drops += 1

    def _count_color(self, frame: StreamFrame) -> None:
        self._clock.observe(frame.host_ns, frame.camera_ns)
        active = self._recording
        if active is None:
            return
        if active.sample_next_frame:  # the recording's first clock sample
            self._clock.flush()
            active.sample_next_frame = False
        if active.last_frame_number is not None:
            # Frame numbers the camera skipped: frames it lost.
            active.errors += max(0, frame.frame_number - active.last_frame_number - 1)
        active.last_frame_number = frame.frame_number
        active.frames += 1
        active.first_ns = frame.camera_ns if active.first_ns is None else active.first_ns
        active.last_ns = frame.camera_ns

    def start_recording(self, path: Path) -> None:
        if self._device is None:
            raise self._error("not open")
        if self._recording is not None:
            raise self._error("already recording")
        partial = prepare_recording(path, self.recording_extension, self.name)
        # A recorder wraps the device and writes the frames that pass through its sensors,
        # so streaming restarts through them (a gap of a few frames).
        self._stop_streaming()
        with self._lock:
            self._clock.flush()
            self._recording = _Recording(path, partial, first_sample=len(self._clock.samples))
        try:
            self._recorder = self._rs.recorder(str(partial), self._device)
            self._start_streaming(self._recorder)
        except RuntimeError as exc:
            with self._lock:
                self._recording = None
            self._recorder = None
            gc.collect()
            self._start_streaming(self._device)
            raise self._error(f"cannot record to {path}: {exc}") from exc
        logger.info("camera %s recording to %s", self.name, path)

    def stop_recording(self) -> RecordingSummary:
        active = self._recording
        if active is None:
            raise self._error("not recording")
        try:
            self._stop_streaming()
        finally:
            with self._lock:
                self._recording = None
                self._clock.flush()
                samples = tuple(self._clock.samples[active.first_sample :])
            # The SDK finalises the file only once every handle to the recorder is gone.
            self._recorder = None
            gc.collect()
        publish_recording(active.partial, active.path)
        self._start_streaming(self._device)
        logger.info("camera %s recorded %d frames to %s", self.name, active.frames, active.path)
        return RecordingSummary(
            path=active.path,
            frames=active.frames,
            grab_errors=active.errors,
            first_timestamp_ns=active.first_ns,
            last_timestamp_ns=active.last_ns,
            clock_samples=samples,
        )

    def grab(self, timeout_s: float = 1.0) -> CameraFrame | None:
        if self._device is None:
            raise self._error("not open")
        try:
            return self._frames.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def timestamp_ns(self) -> int:
        """Now on the camera's clock, from the latest least-latency host/camera pair."""
        with self._lock:
            offset = self._clock.offset_ns()
        if offset is None:
            raise self._error("no frame yet to tie its clock to the host's")
        return time.time_ns() - offset

    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            raise self._error("not open")
        return self._intrinsics

    def clock_samples(self) -> list[ClockSample]:
        with self._lock:
            return list(self._clock.samples)


def _intrinsics(video_profile: Any) -> Intrinsics:
    return Intrinsics.from_realsense(video_profile.get_intrinsics())
