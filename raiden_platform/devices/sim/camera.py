"""SimCamera: the embedded default camera. A pyrealsense2 software device renders the simulated
arms, and the SDK's own recorder writes its recordings, so the real SDK reads them back."""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from raiden_platform.devices.sim.scene import ArmScene, Renderer, default_pose
from raiden_platform.devices.timecode import stamp_timecode
from raiden_platform.errors import CameraError

logger = logging.getLogger(__name__)

DEPTH_UNITS_M = 0.001
HORIZONTAL_FOV_DEG = 56.0
CLOCK_SAMPLE_PERIOD_NS = 1_000_000_000
# Frames a late host can still collect: the SDK's default frames queue size.
TRANSFER_BUFFER_FRAMES = 16
_DEPTH_SENSOR = "Stereo Module"
_COLOR_SENSOR = "RGB Camera"


@dataclass(frozen=True, slots=True)
class _ClockModel:
    """The simulated hardware clock: an offset and a rate error against the host clock."""

    origin_host_ns: int
    offset_ns: int
    drift_ppm: float

    def camera_ns(self, host_ns: int) -> int:
        elapsed = host_ns - self.origin_host_ns
        return self.offset_ns + elapsed + round(elapsed * self.drift_ppm * 1e-6)


@dataclass(slots=True)
class _ActiveRecording:
    path: Path
    partial_path: Path
    recorder: Any
    sensors: list[Any]
    frames: int = 0
    errors: int = 0
    queue_drops: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    samples: list[ClockSample] = field(default_factory=list)
    next_sample_host_ns: int = 0
    start_host_ns: int = 0  # when it started, on host time


class SimCamera(Camera):
    """A simulated RealSense: colour rgb8 and depth z16 at `fps`, drawn from the arms' pose.

    `pose_source(host_ns)` gives the follower arms' joints (7 per arm) at a frame's capture
    instant (sim/follower_states.py). Its hardware clock is `clock_offset_ns + elapsed * (1 +
    clock_drift_ppm * 1e-6)` plus gaussian jitter per frame (clipped below half a period, so
    stamps keep increasing), with `elapsed` the host time since open. Each frame's true host
    capture time (its deadline) is drawn into the colour image as a timecode (timecode.py). With
    `drop_rate` > 0, frames are lost at random but frame numbers advance as a real camera's
    would. Frame numbers (and `CameraFrame.index`) restart at 0 with each recording. `grab()`
    takes from a queue of `queue_size` frames that drops its oldest when full (`queue_drops`).
    Every frame due while it records is in the recording or counted in `grab_errors`: those
    a thread that fell behind (a stalled host) owes at the stop are counted lost by it.
    """

    recording_extension = ".db3"

    def __init__(
        self,
        name: str,
        *,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        serial: str = "sim-0001",
        seed: int = 0,
        clock_offset_ns: int = 0,
        clock_drift_ppm: float = 0.0,
        timestamp_jitter_ns: int = 0,
        drop_rate: float = 0.0,
        trigger_sync: bool = False,
        sensor_noise: bool = False,
        pose_source: Callable[[int], npt.NDArray[np.float64]] | None = None,
        queue_size: int = 4,
        scene: Callable[[Intrinsics], Renderer] | None = None,
    ) -> None:
        """`scene` makes the renderer for the camera's intrinsics; by default the planar
        arms (sim/scene.py), the rig's geometric scene through the factory."""
        if fps <= 0 or width < 16 or height < 16:
            raise ValueError(f"camera {name!r}: invalid stream {width}x{height}@{fps}")
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError(f"camera {name!r}: drop_rate must be in [0, 1), got {drop_rate}")
        import pyrealsense2 as rs  # the vendor SDK loads only when a camera is made

        self._rs, self.name, self.serial = rs, name, serial
        self._width, self._height, self._fps, self._seed = width, height, fps, seed
        self._clock_offset_ns, self._clock_drift_ppm = clock_offset_ns, clock_drift_ppm
        self._jitter_ns, self._drop_rate = timestamp_jitter_ns, drop_rate
        self._trigger_sync = trigger_sync
        self._pose_source = pose_source
        focal_px = width / (2 * math.tan(math.radians(HORIZONTAL_FOV_DEG) / 2))
        self._intrinsics = Intrinsics(width, height, focal_px, focal_px, width / 2, height / 2)
        self._scene: Renderer = (ArmScene(width, height, seed, sensor_noise) if scene is None
                                 else scene(self._intrinsics))  # fmt: skip
        self._queue_size = queue_size
        self._frames: queue.Queue[CameraFrame] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._device: Any = None
        self._sensors: dict[str, tuple[Any, Any]] = {}  # sensor name -> (sensor, profile)
        self._clock: _ClockModel | None = None
        self._recording: _ActiveRecording | None = None
        self._samples: list[ClockSample] = []
        self._next_index = 0
        #: The capture moment (host ns) of the last frame the thread is done with (any way).
        self._handled_host_ns: int | None = None
        #: Frames dropped from the grab queue because nobody took them in time.
        self.queue_drops = 0

    def open(self) -> None:
        if self._thread is not None:
            return
        self._device, self._sensors = self._make_device()
        self._clock = _ClockModel(time.time_ns(), self._clock_offset_ns, self._clock_drift_ppm)
        self._samples, self._next_index, self.queue_drops, self._handled_host_ns = [], 0, 0, None
        self._frames = queue.Queue(maxsize=self._queue_size)
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"sim-camera-{self.name}", daemon=True
        )
        self._thread.start()
        logger.info("sim camera %s open: %dx%d@%d", self.name, self._width, self._height, self._fps)

    def close(self) -> None:
        if self._thread is None:
            return
        if self._recording is not None:
            logger.warning("camera %s closed while recording; finishing the recording", self.name)
            self.stop_recording()
        self._stop.set()
        self._thread.join()
        self._thread, self._device, self._sensors = None, None, {}
        gc.collect()

    def _make_device(self) -> tuple[Any, dict[str, tuple[Any, Any]]]:
        rs = self._rs
        device = rs.software_device()
        device.register_info(rs.camera_info.name, "Raiden Sim Camera")
        device.register_info(rs.camera_info.serial_number, self.serial)
        sensors: dict[str, tuple[Any, Any]] = {}
        streams = ((_DEPTH_SENSOR, rs.stream.depth, rs.format.z16, 2),
                   (_COLOR_SENSOR, rs.stream.color, rs.format.rgb8, 3))  # fmt: skip
        for uid, (sensor_name, kind, fmt, bpp) in enumerate(streams):
            stream = rs.video_stream()
            stream.type, stream.index, stream.uid, stream.fmt, stream.bpp = kind, 0, uid, fmt, bpp
            stream.width, stream.height, stream.fps = self._width, self._height, self._fps
            intr = rs.intrinsics()
            intr.width, intr.height = self._width, self._height
            intr.fx, intr.fy = self._intrinsics.fx, self._intrinsics.fy
            intr.ppx, intr.ppy = self._intrinsics.ppx, self._intrinsics.ppy
            intr.model, intr.coeffs = rs.distortion.brown_conrady, list(self._intrinsics.coeffs)
            stream.intrinsics = intr
            sensor = device.add_sensor(sensor_name)
            sensors[sensor_name] = (sensor, sensor.add_video_stream(stream))
        sensors[_DEPTH_SENSOR][0].add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        sensors[_DEPTH_SENSOR][1].register_extrinsics_to(sensors[_COLOR_SENSOR][1], rs.extrinsics())
        device.create_matcher(rs.matchers.dlr_c)
        return device, sensors

    def start_recording(self, path: Path) -> None:
        if self._thread is None or self._clock is None:
            raise CameraError(f"camera {self.name!r} is not open", device=self.name)
        if self._recording is not None:
            raise CameraError(f"camera {self.name!r} is already recording", device=self.name)
        partial = prepare_recording(path, self.recording_extension, self.name)
        rs = self._rs
        try:
            recorder = rs.recorder(str(partial), self._device)
            by_name = {s.get_info(rs.camera_info.name): s for s in recorder.query_sensors()}
            sensors = [by_name[name] for name in self._sensors]
            for sensor, (_, profile) in zip(sensors, self._sensors.values(), strict=True):
                sensor.open(profile)
            for sensor in sensors:
                sensor.start(lambda _frame: None)  # the recorder writes what passes through
        except RuntimeError as exc:
            message = f"camera {self.name!r}: cannot record to {path}: {exc}"
            raise CameraError(message, device=self.name) from exc
        host_ns = time.time_ns()
        start = ClockSample(host_ns, self._clock.camera_ns(host_ns))
        active = _ActiveRecording(path, partial, recorder, sensors, samples=[start],
                                  next_sample_host_ns=host_ns + CLOCK_SAMPLE_PERIOD_NS,
                                  start_host_ns=host_ns)  # fmt: skip
        with self._lock:
            self._samples.append(start)
            self._next_index, self._recording = 0, active
        logger.info("camera %s recording to %s", self.name, path)

    def stop_recording(self) -> RecordingSummary:
        with self._lock:
            active, self._recording = self._recording, None
            if active is None or self._clock is None:
                raise CameraError(f"camera {self.name!r} is not recording", device=self.name)
            host_ns = time.time_ns()
            stop = ClockSample(host_ns, self._clock.camera_ns(host_ns))
            self._samples.append(stop)
            active.errors += self._undelivered(active.start_host_ns, host_ns)
        active.samples.append(stop)
        try:
            for sensor in active.sensors:
                sensor.stop()
            for sensor in active.sensors:
                sensor.close()
        except RuntimeError as exc:
            message = f"camera {self.name!r}: stopping the recorder: {exc}"
            raise CameraError(message, device=self.name) from exc
        finally:
            # The SDK finalises the file only once every handle to the recorder is gone.
            active.sensors.clear()
            active.recorder = None
            gc.collect()
        publish_recording(active.partial_path, active.path)
        logger.info(
            "camera %s recorded %d frames to %s (%d lost, %d dropped from the grab queue)",
            self.name, active.frames, active.path, active.errors, active.queue_drops,
        )  # fmt: skip
        return RecordingSummary(
            path=active.path,
            frames=active.frames,
            grab_errors=active.errors,
            first_timestamp_ns=active.first_ns,
            last_timestamp_ns=active.last_ns,
            clock_samples=tuple(active.samples),
        )

    def _undelivered(self, start_host_ns: int, stop_host_ns: int) -> int:
        """Frames due (every period after the last one handled) from the start to a period
        before the stop, not delivered: the stop cuts them off. Later ones are on their way."""
        if self._handled_host_ns is None:
            return 0
        period_ns = round(1e9 / self._fps)
        first = max(1, -(-(start_host_ns - self._handled_host_ns) // period_ns))
        last = (stop_host_ns - self._handled_host_ns) // period_ns - 1
        return max(0, last - first + 1)

    def grab(self, timeout_s: float = 1.0) -> CameraFrame | None:
        if self._thread is None:
            raise CameraError(f"camera {self.name!r} is not open", device=self.name)
        try:
            return self._frames.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def timestamp_ns(self) -> int:
        if self._clock is None:
            raise CameraError(f"camera {self.name!r} is not open", device=self.name)
        return self._clock.camera_ns(time.time_ns())

    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def clock_samples(self) -> list[ClockSample]:
        with self._lock:
            return list(self._samples)

    def _run(self) -> None:
        """Frames are due every period (next = previous + period). Their capture moment is
        the deadline, as a camera's shutter does not wait for the host; a host that falls
        behind gets the overdue frames back to back, and loses those beyond what a
        camera's transfer buffer would hold."""
        rng = np.random.default_rng(self._seed)
        period_ns = round(1e9 / self._fps)
        # Capture times are deadlines put on host time with one offset read at the start:
        # reading both clocks per frame would date a frame early by however long the thread
        # was preempted between the two reads, which a starved host turns into a step back.
        deadline_ns = time.monotonic_ns()
        wall_minus_monotonic_ns = time.time_ns() - deadline_ns
        if self._trigger_sync:  # the next multiple of the period on host time: a shared trigger
            deadline_ns += -(deadline_ns + wall_minus_monotonic_ns) % period_ns
        # Jitter under half a period keeps every stream's stamps increasing, by construction.
        max_jitter_ns = period_ns // 2 - 1
        with self._lock:  # the first frame is due now: none is owed before it
            self._handled_host_ns = deadline_ns + wall_minus_monotonic_ns - period_ns
        failures = 0
        while True:
            wait_s = (deadline_ns - time.monotonic_ns()) / 1e9
            if (wait_s > 0 and self._stop.wait(wait_s)) or self._stop.is_set():
                break
            overdue = (time.monotonic_ns() - deadline_ns) // period_ns
            if overdue > TRANSFER_BUFFER_FRAMES:
                lost = overdue - TRANSFER_BUFFER_FRAMES
                deadline_ns += lost * period_ns
                self._skip_frames(lost, deadline_ns - period_ns + wall_minus_monotonic_ns)
            capture_host_ns = deadline_ns + wall_minus_monotonic_ns
            deadline_ns += period_ns
            dropped = bool(rng.random() < self._drop_rate)
            jitter_ns = round(rng.normal(0.0, self._jitter_ns)) if self._jitter_ns else 0
            jitter_ns = max(-max_jitter_ns, min(max_jitter_ns, jitter_ns))
            try:
                self._produce(capture_host_ns, dropped, jitter_ns)
            except Exception:  # the thread is an edge: count, tell once, keep the clock going
                failures += 1
                self._skip_frames(0, capture_host_ns, errors=1)
                if failures == 1:
                    logger.exception("camera %s failed to produce a frame", self.name)

    def _skip_frames(self, count: int, through_host_ns: int, errors: int = 0) -> None:
        with self._lock:
            self._next_index += count
            self._handled_host_ns = through_host_ns
            if self._recording is not None:
                self._recording.errors += count + errors

    def _produce(self, host_ns: int, dropped: bool, jitter_ns: int) -> None:
        assert self._clock is not None
        with self._lock:
            index, active = self._next_index, self._recording
            self._next_index += 1
            if dropped:
                self._handled_host_ns = host_ns
                if active is not None:
                    active.errors += 1
        if dropped:
            return
        camera_ns = self._clock.camera_ns(host_ns) + jitter_ns
        elapsed_s = (host_ns - self._clock.origin_host_ns) / 1e9
        if self._pose_source is not None:  # where the arms were at the capture moment
            pose = self._pose_source(host_ns)
        else:
            pose = default_pose(elapsed_s)
        color, depth = self._scene.render(pose)
        stamp_timecode(color, host_ns)
        with self._lock:
            self._handled_host_ns = host_ns  # recorded, or counted lost by the stop
            if active is not None and active is self._recording:
                self._push(index, camera_ns, color, depth)
                active.frames += 1
                active.first_ns = camera_ns if active.first_ns is None else active.first_ns
                active.last_ns = camera_ns
                if host_ns >= active.next_sample_host_ns:
                    sample = ClockSample(host_ns, self._clock.camera_ns(host_ns))
                    active.samples.append(sample)
                    self._samples.append(sample)
                    active.next_sample_host_ns = host_ns + CLOCK_SAMPLE_PERIOD_NS
        self._offer(CameraFrame(index, camera_ns, time.time_ns(), color, depth), active)

    def _push(
        self,
        index: int,
        camera_ns: int,
        color: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.uint16],
    ) -> None:
        rs = self._rs
        for sensor_name, image, bpp in ((_DEPTH_SENSOR, depth, 2), (_COLOR_SENSOR, color, 3)):
            sensor, profile = self._sensors[sensor_name]
            frame = rs.software_video_frame()
            frame.pixels = image  # the SDK copies the buffer
            frame.bpp, frame.stride = bpp, self._width * bpp
            frame.timestamp = camera_ns / 1e6
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = index
            frame.profile = profile.as_video_stream_profile()
            if bpp == 2:
                frame.depth_units = DEPTH_UNITS_M
            sensor.on_video_frame(frame)

    def _offer(self, frame: CameraFrame, active: _ActiveRecording | None) -> None:
        while True:
            try:
                self._frames.put_nowait(frame)
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    self._frames.get_nowait()
                    self.queue_drops += 1
                    if active is not None:
                        active.queue_drops += 1
