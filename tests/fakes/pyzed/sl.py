"""FAKE `pyzed.sl` FOR TESTS. THIS IS NOT THE ZED SDK AND TALKS TO NO CAMERA.

The smallest subset of the ZED SDK's Python API that `raiden_platform.devices.zed` (live,
recording) and `raiden_platform.conversion.readers.zed_reader` (SVO playback) use, with the
same names and call shapes (checked against stereolabs/zed-python-api `src/pyzed/sl.pyx` and its
generated stubs, and its SVO samples). Tests put `tests/fakes` on sys.path for one test at a
time.

The fake "camera" makes deterministic frames at the configured fps on host time (the real
SDK's clock is host epoch ns too): frame number N of the camera is drawn into the top rows
of the image as 32 black/white cells (`frame_counter` reads it back; see `_images.py`). While
recording it writes an SVO2-LIKE MCAP file (`_svo_file.py`, after
/work/shared/reference/svo2-container-format.md). Real SDK files cannot be produced this way.

SVO playback (`InitParameters.set_from_svo_file`) reads such a file back: the recorded
frames in file order, each redrawn with the camera frame number and image timestamp that
were recorded, then END_OF_SVOFILE_REACHED. Like the real SDK with `svo_real_time_mode`
False, every frame is delivered; get_svo_position() is the position of the frame just
grabbed. A file cut short plays what is readable (a lenient SDK: readers must check).

Failure knobs live on `hardware` (the fake USB bus, global like the real one): which serials
are attached, an error code for open(), a grab that fails every Nth call, an error code for
enable_recording(); for playback, error codes grab() returns at given SVO positions and a
playback that ends early. A fresh import (the test fixture's job) gives a fresh bus.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._images import COUNTER_BITS, COUNTER_CELL, frame_counter  # noqa: F401  (for tests)
from ._images import depth_plane as _depth_plane
from ._images import draw_frame as _draw_frame
from ._svo_file import InvalidSvoFile, RecordedSvo, read_svo2_like
from ._svo_file import Svo2LikeWriter as _Svo2LikeWriter


class ERROR_CODE(enum.Enum):
    # A subset, with the SDK's names and order; codes below SUCCESS are warnings there. The
    # numbers are positions in the SDK's list, a guess (the SDK takes them from its C enum).
    CONFIGURATION_FALLBACK = -4
    SENSORS_DATA_REQUIRED = -3
    CORRUPTED_FRAME = -2
    CAMERA_REBOOTING = -1
    SUCCESS = 0
    FAILURE = 1
    CAMERA_NOT_DETECTED = 4
    INVALID_SVO_FILE = 11
    SVO_RECORDING_ERROR = 12
    SVO_UNSUPPORTED_COMPRESSION = 13
    END_OF_SVOFILE_REACHED = 14
    INVALID_FUNCTION_PARAMETERS = 17
    INVALID_FUNCTION_CALL = 21
    CAMERA_FAILED_TO_SETUP = 26


class RESOLUTION(enum.Enum):
    HD2K = (2208, 1242)
    HD1080 = (1920, 1080)
    HD1200 = (1920, 1200)
    HD720 = (1280, 720)
    SVGA = (960, 600)
    VGA = (672, 376)
    AUTO = (0, 0)  # the fake picks HD720


# Enums the driver uses, with the SDK's member names (values are the fake's own).
DEPTH_MODE = enum.Enum(
    "DEPTH_MODE", "NONE PERFORMANCE QUALITY ULTRA NEURAL_LIGHT NEURAL NEURAL_PLUS"
)
VIEW = enum.Enum("VIEW", "LEFT RIGHT")
MEASURE = enum.Enum("MEASURE", "DEPTH")
MEM = enum.Enum("MEM", "CPU")
TIME_REFERENCE = enum.Enum("TIME_REFERENCE", "IMAGE CURRENT")
SVO_COMPRESSION_MODE = enum.Enum(
    "SVO_COMPRESSION_MODE", "LOSSLESS H264 H265 H264_LOSSLESS H265_LOSSLESS"
)
MODEL = enum.Enum("MODEL", "ZED ZED_M ZED2 ZED2i ZED_X ZED_XM")
CAMERA_STATE = enum.Enum("CAMERA_STATE", "AVAILABLE NOT_AVAILABLE")


class UNIT(enum.Enum):
    MILLIMETER = 1.0
    CENTIMETER = 10.0
    METER = 1000.0


class Timestamp:
    def __init__(self, ns: int = 0) -> None:
        self.data_ns = ns

    def get_nanoseconds(self) -> int:
        return self.data_ns


@dataclass
class Resolution:
    width: int = 0
    height: int = 0


@dataclass
class CameraParameters:
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    # [k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4], as the SDK documents `disto`.
    disto: list[float] = field(default_factory=lambda: [0.0] * 12)
    image_size: Resolution = field(default_factory=Resolution)


@dataclass
class CalibrationParameters:
    left_cam: CameraParameters = field(default_factory=CameraParameters)
    right_cam: CameraParameters = field(default_factory=CameraParameters)


@dataclass
class CameraConfiguration:
    resolution: Resolution
    fps: float
    calibration_parameters: CalibrationParameters
    firmware_version: int = 1523


@dataclass
class CameraInformation:
    serial_number: int
    camera_model: MODEL
    camera_configuration: CameraConfiguration


@dataclass
class DeviceProperties:
    serial_number: int
    camera_model: MODEL = MODEL.ZED2i
    camera_state: CAMERA_STATE = CAMERA_STATE.AVAILABLE
    id: int = 0


class InitParameters:
    def __init__(self) -> None:
        # The SDK's defaults (its __cinit__): AUTO resolution, fps 0, NEURAL depth, millimetres.
        self.camera_resolution = RESOLUTION.AUTO
        self.camera_fps = 0
        self.depth_mode = DEPTH_MODE.NEURAL
        self.coordinate_units = UNIT.MILLIMETER
        self.serial_number = 0
        self.svo_real_time_mode = False
        # The SDK keeps the SVO path in `input` (an InputType); `svo_input_filename` is the
        # name its older constructor argument had, kept here so tests can read it.
        self.svo_input_filename = ""

    def set_from_serial_number(self, serial_number: int, bus_type: Any = None) -> None:
        self.serial_number = serial_number

    def set_from_svo_file(self, svo_input_filename: str) -> None:
        self.svo_input_filename = svo_input_filename


class RuntimeParameters:
    def __init__(self, enable_depth: bool = True) -> None:
        self.enable_depth = enable_depth


class RecordingParameters:
    def __init__(
        self,
        video_filename: str = "myRecording.svo2",
        compression_mode: SVO_COMPRESSION_MODE = SVO_COMPRESSION_MODE.H264,
        target_framerate: int = 0,
        bitrate: int = 0,
        transcode_streaming_input: bool = False,
    ) -> None:
        self.video_filename = video_filename
        self.compression_mode = compression_mode


class Mat:
    def __init__(self) -> None:
        self._data: Any = np.zeros((0, 0, 4), np.uint8)

    def get_data(self, memory_type: MEM = MEM.CPU, deep_copy: bool = False) -> Any:
        return self._data.copy() if deep_copy else self._data


@dataclass
class FakeHardware:
    """The fake bus and its failure knobs. `attached` maps serial -> model."""

    attached: dict[int, MODEL] = field(default_factory=dict)
    open_error: ERROR_CODE | None = None
    grab_fail_every: int = 0  # every Nth grab() call fails; 0 = never
    grab_error: ERROR_CODE = ERROR_CODE.CORRUPTED_FRAME
    recording_error: ERROR_CODE | None = None
    # SVO playback: grab() at these positions returns the code (the frame is consumed), and
    # a playback that ends (END_OF_SVOFILE_REACHED) after this many frames.
    svo_grab_errors: dict[int, ERROR_CODE] = field(default_factory=dict)
    svo_end_after: int | None = None
    opened_with: list[InitParameters] = field(default_factory=list)
    recordings: list[RecordingParameters] = field(default_factory=list)


hardware = FakeHardware()

FOCAL_PX_PER_WIDTH = 0.55  # a plausible fx / width for a ZED at HD720


class Camera:
    def __init__(self) -> None:
        self._opened = False
        self._serial = 0
        self._model = MODEL.ZED2i
        self._size = Resolution()
        self._fps = 30
        self._unit = UNIT.MILLIMETER
        self._depth = False
        self._t0_ns = 0
        self._number = -1  # camera frame number of the last frame handed out
        self._calls = 0
        self._writer: _Svo2LikeWriter | None = None
        self._left = np.zeros((0, 0, 4), np.uint8)
        self._image_ns = 0
        self._runtime_depth = True
        self._svo: RecordedSvo | None = None  # set while playing an SVO file
        self._svo_position = -1  # position of the frame last grabbed from it

    @staticmethod
    def get_device_list() -> list[DeviceProperties]:
        return [DeviceProperties(s, m, id=i) for i, (s, m) in enumerate(hardware.attached.items())]

    def open(self, py_init: InitParameters | None = None) -> ERROR_CODE:
        init = py_init or InitParameters()
        hardware.opened_with.append(init)
        if hardware.open_error is not None:
            return hardware.open_error
        if init.svo_input_filename:
            return self._open_svo(init)
        serial = init.serial_number or next(iter(hardware.attached), 0)
        if serial not in hardware.attached:
            return ERROR_CODE.CAMERA_NOT_DETECTED
        if not isinstance(init.camera_resolution, RESOLUTION):
            return ERROR_CODE.INVALID_FUNCTION_PARAMETERS
        self._serial, self._model, self._opened = serial, hardware.attached[serial], True
        auto = init.camera_resolution is RESOLUTION.AUTO
        self._size = Resolution(*(RESOLUTION.HD720 if auto else init.camera_resolution).value)
        self._fps = init.camera_fps or 30
        self._unit = init.coordinate_units
        self._depth = init.depth_mode is not DEPTH_MODE.NONE
        self._t0_ns = time.time_ns()
        return ERROR_CODE.SUCCESS

    def _open_svo(self, init: InitParameters) -> ERROR_CODE:
        # The file decides size, fps and camera; camera_resolution and camera_fps are ignored.
        try:
            svo = read_svo2_like(init.svo_input_filename)
        except InvalidSvoFile:
            return ERROR_CODE.INVALID_SVO_FILE
        self._svo, self._svo_position, self._opened = svo, -1, True
        self._serial, self._model = svo.serial, MODEL.__members__.get(svo.model, MODEL.ZED2i)
        self._size, self._fps = Resolution(svo.width, svo.height), svo.fps
        self._unit = init.coordinate_units
        self._depth = init.depth_mode is not DEPTH_MODE.NONE
        return ERROR_CODE.SUCCESS

    def close(self) -> None:
        self.disable_recording()
        self._opened = False
        self._svo = None

    def grab(self, py_runtime: RuntimeParameters | None = None) -> ERROR_CODE:
        if not self._opened:
            return ERROR_CODE.CAMERA_NOT_DETECTED
        if self._svo is not None:
            return self._grab_svo(self._svo, py_runtime)
        period_ns = 1_000_000_000 // self._fps
        latest = (time.time_ns() - self._t0_ns) // period_ns
        if latest <= self._number:  # wait for the next frame, as the real grab() blocks
            latest = self._number + 1
            time.sleep(max(0.0, (self._t0_ns + latest * period_ns - time.time_ns()) / 1e9))
        self._number = latest  # a late caller skips frames, like a real camera
        self._calls += 1
        if hardware.grab_fail_every and self._calls % hardware.grab_fail_every == 0:
            return hardware.grab_error
        self._image_ns = self._t0_ns + latest * period_ns
        self._left = _draw_frame(self._size.width, self._size.height, latest)
        self._runtime_depth = py_runtime is None or py_runtime.enable_depth
        if self._writer is not None:
            self._writer.add_frame(self._image_ns, latest)
        return ERROR_CODE.SUCCESS

    def _grab_svo(self, svo: RecordedSvo, py_runtime: RuntimeParameters | None) -> ERROR_CODE:
        end = len(svo.frames) if hardware.svo_end_after is None else hardware.svo_end_after
        if self._svo_position + 1 >= min(end, len(svo.frames)):
            return ERROR_CODE.END_OF_SVOFILE_REACHED
        self._svo_position += 1
        if self._svo_position in hardware.svo_grab_errors:
            return hardware.svo_grab_errors[self._svo_position]
        frame = svo.frames[self._svo_position]
        self._number, self._image_ns = frame.number, frame.timestamp_ns
        self._left = _draw_frame(self._size.width, self._size.height, frame.number)
        self._runtime_depth = py_runtime is None or py_runtime.enable_depth
        return ERROR_CODE.SUCCESS

    def get_svo_position(self) -> int:
        return max(self._svo_position, 0) if self._svo is not None else -1

    def get_svo_number_of_frames(self) -> int:
        return len(self._svo.frames) if self._svo is not None else -1  # -1: not an SVO

    def retrieve_image(self, py_mat: Mat, view: VIEW = VIEW.LEFT, *args: Any) -> ERROR_CODE:
        if not self._opened or self._image_ns == 0 or view is not VIEW.LEFT:
            return ERROR_CODE.INVALID_FUNCTION_CALL
        py_mat._data = self._left
        return ERROR_CODE.SUCCESS

    def retrieve_measure(
        self, py_mat: Mat, measure: MEASURE = MEASURE.DEPTH, *args: Any
    ) -> ERROR_CODE:
        if not (self._opened and self._depth and self._runtime_depth and self._image_ns):
            return ERROR_CODE.INVALID_FUNCTION_CALL
        w, h = self._size.width, self._size.height
        py_mat._data = _depth_plane(w, h, self._unit.value, self._number)
        return ERROR_CODE.SUCCESS

    def get_timestamp(self, time_reference: TIME_REFERENCE) -> Timestamp:
        if time_reference is TIME_REFERENCE.IMAGE:
            return Timestamp(self._image_ns)
        return Timestamp(time.time_ns() if self._opened else 0)

    def get_camera_information(self, resizer: Any = None) -> CameraInformation:
        # `calibration_parameters` describes the rectified images: no distortion.
        w, h = self._size.width, self._size.height
        left = CameraParameters(
            fx=FOCAL_PX_PER_WIDTH * w, fy=FOCAL_PX_PER_WIDTH * w, cx=(w - 1) / 2,
            cy=(h - 1) / 2, image_size=Resolution(w, h),
        )  # fmt: skip
        calib = CalibrationParameters(left_cam=left, right_cam=left)
        config = CameraConfiguration(Resolution(w, h), float(self._fps), calib)
        return CameraInformation(self._serial, self._model, config)

    def enable_recording(self, record: RecordingParameters) -> ERROR_CODE:
        hardware.recordings.append(record)
        if not self._opened:
            return ERROR_CODE.CAMERA_NOT_DETECTED
        if hardware.recording_error is not None:
            return hardware.recording_error
        try:
            self._writer = _Svo2LikeWriter(
                record.video_filename, self._serial, self._size, self._fps,
                record.compression_mode, self._model.name,
            )  # fmt: skip
        except OSError:
            return ERROR_CODE.SVO_RECORDING_ERROR
        return ERROR_CODE.SUCCESS

    def disable_recording(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
