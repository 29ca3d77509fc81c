"""Reading ZED recordings (`.svo2`) frame by frame through the ZED SDK's Python API.

The SDK decodes the video and computes depth (SVO2 stores none; Raiden records with depth
NONE), so `pyzed.sl` is imported when a reader is constructed, never when this module is
imported: the package works on machines without the SDK (it needs CUDA and Stereolabs'
installer; PyPI's `pyzed` is an unrelated package). No SDK object leaves this module.

Nothing is skipped silently. Before the SDK sees the file, the container inspector
(`svo2_inspector`, no SDK needed) counts the frames it holds and rejects a file cut short;
a grab error other than the end of the file raises; and a playback that ends with fewer
frames than the container holds raises. Images are the SDK's rectified left view, so the
intrinsics are those of `calibration_parameters` (not `_raw`), whose distortion is zero.

SDK names were checked against stereolabs/zed-python-api `src/pyzed/sl.pyx` and its SVO
playback and export samples.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from raiden_platform.conversion.frames import CameraFrame, CameraInfo, Intrinsics
from raiden_platform.conversion.readers.svo2_inspector import Svo2Report, inspect_svo2
from raiden_platform.conversion.writers import depth_to_millimetres
from raiden_platform.errors import EpisodeDataError
from raiden_platform.zed_sdk import sdk_member

logger = logging.getLogger(__name__)

SDK_MISSING = (
    "the ZED SDK is not installed (its Python API pyzed.sl cannot be imported; install the "
    "ZED SDK and run its get_python_api.py, not PyPI's unrelated 'pyzed')"
)
_MILLIMETRE_M = 0.001  # the reader opens the SVO with UNIT.MILLIMETER


def _unreadable(path: Path, message: str) -> EpisodeDataError:
    return EpisodeDataError(f"{path}: {message}", path=str(path))


class ZedReader:
    """One `.svo2` recording, opened for playback at construction. Colour is the rectified
    left image as RGB; depth (None with `depth_mode="NONE"`) is uint16 millimetres, 0 where
    unknown; timestamps are the SDK's image times, host epoch ns. `frame_number` is the
    frame's position in the file."""

    def __init__(self, path: Path, *, depth_mode: str = "NEURAL") -> None:
        self.path = Path(path)
        self._sl = _import_sdk(self.path)
        self._depth_enabled = depth_mode != "NONE"
        depth = sdk_member(self._sl, "DEPTH_MODE", depth_mode)
        # Raises EpisodeDataError for a missing or unreadable file.
        self._container = inspect_svo2(self.path)
        _check_container(self.path, self._container)
        self._iterated = False
        self._zed: Any = self._open(depth)
        try:
            self._info = self._read_info(depth_mode)
        except BaseException:
            self.close()
            raise
        logger.info(
            "opened %s: %s SN %s, %d frames, depth %s",
            self.path, self._info.model, self._info.serial, self._container.frame_count,
            depth_mode,
        )  # fmt: skip

    @property
    def info(self) -> CameraInfo:
        return self._info

    def frames(self) -> Iterator[CameraFrame]:
        """Every frame, in file order; raises EpisodeDataError on a bad frame or, at the end,
        when the SDK delivered fewer frames than the container holds. Closes the SDK camera
        when done."""
        if self._iterated:
            raise RuntimeError(f"frames() of {self.path} can be iterated only once")
        self._iterated = True
        return self._frames()

    def close(self) -> None:
        zed, self._zed = self._zed, None
        if zed is not None:
            zed.close()

    def __enter__(self) -> ZedReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- SDK side ----------------------------------------------------------------------------

    def _open(self, depth: Any) -> Any:
        sl = self._sl
        init = sl.InitParameters()
        init.set_from_svo_file(str(self.path))
        init.svo_real_time_mode = False  # every frame, as fast as decoding goes; none skipped
        init.depth_mode = depth
        init.coordinate_units = sl.UNIT.MILLIMETER
        zed = sl.Camera()
        code = zed.open(init)
        if code != sl.ERROR_CODE.SUCCESS:
            zed.close()
            raise _unreadable(self.path, f"the ZED SDK cannot open it: {_enum_name(code)}")
        return zed

    def _read_info(self, depth_mode: str) -> CameraInfo:
        information = self._zed.get_camera_information()
        config = information.camera_configuration
        sdk_frames = int(self._zed.get_svo_number_of_frames())
        return CameraInfo(
            model=_enum_name(information.camera_model),
            serial=str(information.serial_number),
            fps=float(config.fps),
            clock="host",
            color=Intrinsics.from_zed(config.calibration_parameters.left_cam),
            has_depth=self._depth_enabled,
            expected_frames=sdk_frames if sdk_frames >= 0 else None,
            extra={
                "depth_mode": depth_mode,
                "container_frames": self._container.frame_count,
                "container_problems": list(self._container.problems),
            },
        )

    def _frames(self) -> Iterator[CameraFrame]:
        sl, path = self._sl, self.path
        runtime = sl.RuntimeParameters()
        runtime.enable_depth = self._depth_enabled
        image, depth = sl.Mat(), sl.Mat()
        delivered = 0
        try:
            while True:
                zed = self._require_open()
                code = zed.grab(runtime)
                if code == sl.ERROR_CODE.END_OF_SVOFILE_REACHED:
                    break
                position = int(zed.get_svo_position())
                # Warnings such as CORRUPTED_FRAME are below SUCCESS in SDK 5, but a frame
                # with one is not one we want: anything but SUCCESS is an error.
                if code != sl.ERROR_CODE.SUCCESS:
                    raise _unreadable(
                        path, f"the ZED SDK failed to read frame {position} (SVO position; "
                        f"{delivered} frames read before it): {_enum_name(code)}",
                    )  # fmt: skip
                self._check(zed.retrieve_image(image, sl.VIEW.LEFT), "retrieve_image", position)
                bgra = image.get_data()  # VIEW.LEFT is BGRA, U8_C4
                color = np.ascontiguousarray(bgra[:, :, 2::-1], dtype=np.uint8)  # a copy, RGB
                depth_mm = None
                if self._depth_enabled:
                    code = zed.retrieve_measure(depth, sl.MEASURE.DEPTH)
                    self._check(code, "retrieve_measure(DEPTH)", position)
                    depth_mm = depth_to_millimetres(depth.get_data(), units_m=_MILLIMETRE_M)
                timestamp = zed.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_nanoseconds()
                delivered += 1
                yield CameraFrame(position, int(timestamp), color, depth_mm)
        finally:
            self.close()
        self._check_count(delivered)

    def _check_count(self, delivered: int) -> None:
        held = self._container.frame_count
        if delivered < held:
            raise _unreadable(
                self.path, f"the ZED SDK delivered {delivered} frames; the container holds {held}"
            )
        expected = self._info.expected_frames
        if delivered > held or (expected is not None and delivered != expected):
            logger.warning(
                "%s: the ZED SDK delivered %d frames, said it holds %s; the container holds %d",
                self.path, delivered, expected, held,
            )  # fmt: skip
        logger.debug("read %s: %d frames", self.path, delivered)

    def _require_open(self) -> Any:
        if self._zed is None:
            raise RuntimeError(f"the reader of {self.path} is closed")
        return self._zed

    def _check(self, code: Any, call: str, position: int) -> None:
        if code != self._sl.ERROR_CODE.SUCCESS:
            raise _unreadable(
                self.path, f"the ZED SDK's {call} failed at frame {position}: {_enum_name(code)}"
            )


def _import_sdk(path: Path) -> Any:
    try:
        import pyzed.sl as sl
    except ImportError as exc:  # also PyPI's unrelated `pyzed`, which has no `sl`
        raise _unreadable(path, f"cannot read it: {SDK_MISSING}") from exc
    return sl


def _check_container(path: Path, report: Svo2Report) -> None:
    """Refuse what the SDK should not be trusted with: not an SVO2 at all, a file cut short
    (the SDK may play its readable part as if it were whole), or one without video."""
    if not report.magic_ok or report.truncated or report.frame_count == 0:
        found = "; ".join(report.problems) or "no video frames"
        raise _unreadable(path, f"not a complete SVO2 recording: {found}")
    if report.problems:
        logger.warning("%s: %s", path, "; ".join(report.problems))


def _enum_name(code: Any) -> str:
    # pyzed's enums are enum.Enum; their str() is the SDK's description, the name is stable.
    name = getattr(code, "name", None)
    return str(name) if name is not None else str(code)
