"""ZED stereo cameras through the ZED SDK's Python API (`pyzed.sl`), recording SVO2.

`pyzed.sl` is imported when a ZedCamera is constructed, never when this module is imported,
so the package works on machines without the SDK (it needs CUDA and Stereolabs' installer;
PyPI's `pyzed` is an unrelated package). Nothing from the SDK leaves this module: frames are
numpy arrays and the values are our dataclasses.

Clock: the ZED SDK stamps images and answers "now" on the host's epoch clock (ns), so when a
ZED is the episode's reference camera its `timestamp_ns()` is the robot clock and frame
stamps need no offset. `clock_samples()` still records host/camera pairs to check that.

SDK names were checked against stereolabs/zed-python-api `src/pyzed/sl.pyx` (SDK 5.x) and its
generated stubs, and the stereolabs/zed-sdk Python samples; the few that are not are marked.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.atomic_files import fsync_dir
from raiden_platform.devices.camera import (
    Camera,
    CameraFrame,
    ClockSample,
    Intrinsics,
    RecordingSummary,
)
from raiden_platform.errors import CameraError, ConfigError, DeviceNotFoundError
from raiden_platform.zed_sdk import sdk_member

logger = logging.getLogger(__name__)

COMPRESSIONS = ("H264", "H265", "LOSSLESS")
SDK_MISSING = (
    "the ZED SDK's Python API (pyzed.sl) is not installed: install the ZED SDK and run its "
    "get_python_api.py (PyPI's 'pyzed' is a different, unrelated package)"
)
_GRAB_ERROR_LOG_INTERVAL_S = 5.0
_UINT16_MAX = 65535


@dataclass(slots=True)
class _Recording:
    path: Path
    temp_path: Path
    first_sample: int  # index of its first clock sample
    next_sample_at: float  # time.monotonic() of the next periodic clock sample
    frames: int = 0
    grab_errors: int = 0
    first_timestamp_ns: int | None = None
    last_timestamp_ns: int | None = None


class ZedCamera(Camera):
    """One ZED (ZED 2/2i/X...) opened by serial. Colour frames are the left image as RGB;
    depth frames (unless `depth_mode="NONE"`) are uint16 millimetres, 0 where unknown."""

    recording_extension = ".svo2"
    #: How often host/camera clock pairs are taken while recording.
    clock_sample_interval_s: float = 1.0

    def __init__(
        self,
        name: str,
        *,
        serial: int | str,
        resolution: str = "HD720",
        fps: int = 30,
        compression: str = "H264",
        depth_mode: str = "NEURAL",
    ) -> None:
        self.name = name
        self.serial = _parse_serial(name, serial)
        if fps <= 0:
            raise ConfigError(f"ZED camera {name!r}: fps must be positive, not {fps}")
        if compression not in COMPRESSIONS:
            raise ConfigError(
                f"ZED camera {name!r}: compression {compression!r} is not one of {COMPRESSIONS}"
            )
        self.fps = fps
        self._sl = _import_sdk(name)
        context = f"ZED camera {name!r}:"
        self._resolution = sdk_member(self._sl, "RESOLUTION", resolution, context)
        self._depth_mode = sdk_member(self._sl, "DEPTH_MODE", depth_mode, context)
        self._compression = sdk_member(self._sl, "SVO_COMPRESSION_MODE", compression, context)
        self._depth_enabled = depth_mode != "NONE"
        self._zed: Any = None
        self._runtime: Any = None
        self._image: Any = None
        self._depth: Any = None
        self._lock = threading.Lock()  # guards the clock samples, read from other threads
        self._clock: list[ClockSample] = []
        self._recording: _Recording | None = None
        self._frame_index = 0
        self._grab_errors = 0
        self._unlogged_errors = 0
        self._last_error_log = float("-inf")

    # -- lifecycle -------------------------------------------------------------------------

    def open(self) -> None:
        if self._zed is not None:
            return
        sl = self._sl
        init = sl.InitParameters()
        init.set_from_serial_number(self.serial)
        init.camera_resolution = self._resolution
        init.camera_fps = self.fps
        init.depth_mode = self._depth_mode
        init.coordinate_units = sl.UNIT.MILLIMETER  # depth frames are uint16 mm
        zed = sl.Camera()
        code = zed.open(init)
        if code != sl.ERROR_CODE.SUCCESS:
            zed.close()
            attached = self._attached_serials()
            if self.serial not in attached:
                listed = ", ".join(map(str, attached)) or "none"
                raise DeviceNotFoundError(
                    f"ZED camera {self.name!r}: no ZED with serial {self.serial} is connected "
                    f"(connected ZED serials: {listed})"
                )
            raise self._error(f"open failed: {_code_name(code)}")
        info = zed.get_camera_information()
        if int(info.serial_number) != self.serial:
            zed.close()
            raise self._error(f"the SDK opened serial {info.serial_number} instead")
        self._zed = zed
        self._runtime = sl.RuntimeParameters()
        self._runtime.enable_depth = self._depth_enabled
        self._image = sl.Mat()
        self._depth = sl.Mat()
        self._frame_index = 0
        self._grab_errors = 0
        with self._lock:
            self._clock.clear()
        self._sample_clock()
        config = info.camera_configuration
        logger.info(
            "ZED %s (SN %d) open: %dx%d at %s fps",
            self.name, self.serial, config.resolution.width, config.resolution.height,
            config.fps,
        )  # fmt: skip

    def close(self) -> None:
        zed = self._zed
        if zed is None:
            return
        rec = self._recording
        if rec is not None:
            # Not a clean stop: the file keeps its temporary name, so it is never mistaken
            # for a finished recording.
            zed.disable_recording()
            self._recording = None
            logger.warning(
                "ZED %s closed while recording; the partial file stays at %s",
                self.name, rec.temp_path,
            )  # fmt: skip
        zed.close()
        self._zed = None
        if self._grab_errors:
            logger.warning("ZED %s: %d failed grabs since open", self.name, self._grab_errors)

    # -- recording -------------------------------------------------------------------------

    def start_recording(self, path: Path) -> None:
        zed = self._require_open()
        path = Path(path)
        if self._recording is not None:
            raise self._error(f"already recording to {self._recording.path}")
        if path.suffix != self.recording_extension:
            raise ValueError(f"ZED recordings end in {self.recording_extension}: {path}")
        if path.exists():
            raise FileExistsError(f"ZED camera {self.name!r}: {path} already exists")
        # Written under a unique temporary name beside the target (the SDK picks the format
        # from the extension), renamed into place only by stop_recording().
        temp_path = path.with_name(f".{path.stem}.partial-{uuid.uuid4().hex[:8]}{path.suffix}")
        params = self._sl.RecordingParameters(str(temp_path), self._compression)
        self._check(zed.enable_recording(params), f"enable_recording({temp_path})")
        with self._lock:
            first_sample = len(self._clock)
        self._recording = _Recording(
            path, temp_path, first_sample, time.monotonic() + self.clock_sample_interval_s
        )
        self._frame_index = 0
        self._sample_clock()
        logger.info("ZED %s recording to %s", self.name, path)

    def stop_recording(self) -> RecordingSummary:
        zed = self._require_open()
        rec = self._recording
        if rec is None:
            raise self._error("stop_recording() without start_recording()")
        self._sample_clock()
        zed.disable_recording()  # returns nothing; the file below is the check
        self._recording = None
        if not rec.temp_path.is_file():
            raise self._error(f"the SDK wrote no recording at {rec.temp_path}")
        _fsync(rec.temp_path)
        os.replace(rec.temp_path, rec.path)
        _fsync(rec.path.parent)
        with self._lock:
            samples = tuple(self._clock[rec.first_sample :])
        logger.info(
            "ZED %s recorded %d frames to %s (%d failed grabs)",
            self.name, rec.frames, rec.path, rec.grab_errors,
        )  # fmt: skip
        return RecordingSummary(
            path=rec.path,
            frames=rec.frames,
            grab_errors=rec.grab_errors,
            first_timestamp_ns=rec.first_timestamp_ns,
            last_timestamp_ns=rec.last_timestamp_ns,
            clock_samples=samples,
        )

    # -- frames ----------------------------------------------------------------------------

    def grab(self, timeout_s: float = 1.0) -> CameraFrame | None:
        """The next frame. The SDK's grab() has no timeout: it blocks until the next frame
        (1/fps) or returns an error code, so `timeout_s` is not needed here. A failed grab is
        counted (and logged at a limited rate) and gives None. While recording, the SDK adds
        each successfully grabbed frame to the file, and `index` is its position there."""
        zed = self._require_open()
        sl = self._sl
        code = zed.grab(self._runtime)
        host_ns = time.time_ns()
        # SDK 5 reports warnings as codes below SUCCESS (samples test `<= SUCCESS`), but some
        # pyzed builds lack enum ordering (stereolabs/zed-sdk#710); equality works in all, and
        # a frame with a warning (e.g. CORRUPTED_FRAME) is not one we want.
        if code != sl.ERROR_CODE.SUCCESS:
            self._count_grab_error(code)
            return None
        self._check(zed.retrieve_image(self._image, sl.VIEW.LEFT), "retrieve_image(LEFT)")
        bgra = self._image.get_data()  # VIEW.LEFT is BGRA, U8_C4 (sl.pyx VIEW docs)
        color: npt.NDArray[np.uint8] = np.ascontiguousarray(bgra[:, :, 2::-1])  # copy: RGB
        depth = None
        if self._depth_enabled:
            code = zed.retrieve_measure(self._depth, sl.MEASURE.DEPTH)
            self._check(code, "retrieve_measure(DEPTH)")
            depth = _depth_to_uint16(self._depth.get_data())
        timestamp_ns = int(zed.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_nanoseconds())
        frame = CameraFrame(self._frame_index, timestamp_ns, host_ns, color, depth)
        self._frame_index += 1
        rec = self._recording
        if rec is not None:
            rec.frames += 1
            if rec.first_timestamp_ns is None:
                rec.first_timestamp_ns = timestamp_ns
            rec.last_timestamp_ns = timestamp_ns
            if time.monotonic() >= rec.next_sample_at:
                rec.next_sample_at = time.monotonic() + self.clock_sample_interval_s
                self._sample_clock()
        return frame

    def timestamp_ns(self) -> int:
        zed = self._require_open()
        return int(zed.get_timestamp(self._sl.TIME_REFERENCE.CURRENT).get_nanoseconds())

    def intrinsics(self) -> Intrinsics:
        """The left camera as the SDK delivers its images (rectified: no distortion)."""
        zed = self._require_open()
        calibration = zed.get_camera_information().camera_configuration.calibration_parameters
        return Intrinsics.from_zed(calibration.left_cam)

    def clock_samples(self) -> list[ClockSample]:
        with self._lock:
            return list(self._clock)

    # -- helpers ---------------------------------------------------------------------------

    def _require_open(self) -> Any:
        if self._zed is None:
            raise self._error("camera is not open")
        return self._zed

    def _error(self, what: str) -> CameraError:
        return CameraError(f"ZED camera {self.name!r} (SN {self.serial}): {what}", self.name)

    def _check(self, code: Any, call: str) -> None:
        if code != self._sl.ERROR_CODE.SUCCESS:
            raise self._error(f"{call} failed: {_code_name(code)}")

    def _attached_serials(self) -> list[int]:
        return sorted(int(dev.serial_number) for dev in self._sl.Camera.get_device_list())

    def _sample_clock(self) -> None:
        # The host reading is the midpoint of two around the SDK call, halving its bias.
        zed = self._zed
        before = time.time_ns()
        camera_ns = int(zed.get_timestamp(self._sl.TIME_REFERENCE.CURRENT).get_nanoseconds())
        after = time.time_ns()
        with self._lock:
            self._clock.append(ClockSample(host_ns=(before + after) // 2, camera_ns=camera_ns))

    def _count_grab_error(self, code: Any) -> None:
        self._grab_errors += 1
        if self._recording is not None:
            self._recording.grab_errors += 1
        self._unlogged_errors += 1
        now = time.monotonic()
        if now - self._last_error_log >= _GRAB_ERROR_LOG_INTERVAL_S:
            logger.warning(
                "ZED %s: grab failed with %s (%d failures since the last report, %d since open)",
                self.name, _code_name(code), self._unlogged_errors, self._grab_errors,
            )  # fmt: skip
            self._unlogged_errors = 0
            self._last_error_log = now


def _import_sdk(name: str) -> Any:
    try:
        import pyzed.sl as sl
    except ImportError as exc:  # also PyPI's unrelated `pyzed`, which has no `sl`
        raise CameraError(f"ZED camera {name!r}: {SDK_MISSING}", name) from exc
    return sl


def _parse_serial(name: str, serial: int | str) -> int:
    text = str(serial).strip()
    if not text.isdigit():
        raise ConfigError(f"ZED camera {name!r}: serial must be a number, not {serial!r}")
    return int(text)


def _code_name(code: Any) -> str:
    # pyzed's ERROR_CODE is an enum.Enum whose str() is the SDK's description.
    name = getattr(code, "name", None)
    return str(name) if name is not None else str(code)


def _depth_to_uint16(depth_mm: npt.NDArray[np.float32]) -> npt.NDArray[np.uint16]:
    """Float millimetres (NaN/inf where unknown) to uint16 mm, 0 = unknown; clipped at
    65.535 m, far beyond a ZED's range."""
    finite = np.where(np.isfinite(depth_mm), depth_mm, 0.0)
    return np.clip(np.rint(finite), 0, _UINT16_MAX).astype(np.uint16)


def _fsync(path: Path) -> None:
    """Flush a file, or a directory entry after a rename, to disk."""
    fsync_dir(path)  # opening read-only and fsyncing works for files and directories alike
