"""A RealSense recording as a `CameraReader`: colour paired with depth, depth aligned to colour.

Sensor-level playback (`realsense_reader`) hands over colour and depth as separate frames,
each with its own counter and timestamp. They are paired here by timestamp: a depth frame
within half a period of a colour frame is its partner; a colour frame without one gets no
depth (counted), and a depth frame without a colour frame is dropped (counted). Depth is
then mapped onto the colour image's pixel grid with the recording's intrinsics and
extrinsics, and converted to millimetres.

Where a `.db3` stores its frames as PNG (the 2.59 recorder does), they come straight from
the container (`rosbag_frames`) instead of the SDK's playback: colour still encoded, so it
can be written out as is (`CameraFrame.color_png`) and is decoded only if something needs
the pixels; depth likewise (`CameraFrame.depth_png`) when alignment would not change it
(depth registered to colour, 1 mm units), else decoded here and aligned.
"""

from __future__ import annotations

import heapq
import logging
from collections import deque
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion.frames import CameraFrame, CameraInfo, ClockKind, Intrinsics
from raiden_platform.conversion.readers.depth_align import DepthAligner, Extrinsics
from raiden_platform.conversion.readers.realsense_reader import (
    COUNTED_SUFFIXES,
    RealSenseFrame,
    count_container_frames,
    read_realsense_frames,
)
from raiden_platform.conversion.readers.rosbag_frames import png_streams, read_container_frames
from raiden_platform.conversion.writers import MILLIMETRE, decode_png, png_depth_size
from raiden_platform.errors import EpisodeDataError

logger = logging.getLogger(__name__)

_HOST_DOMAINS = ("system_time", "global_time")
_PAIRING_BACKLOG = 8  # colour frames held while waiting for depth before giving up on it


def _intrinsics(profile: Any) -> Intrinsics:
    return Intrinsics.from_realsense(profile.as_video_stream_profile().get_intrinsics())


def _device_info(rs: Any, device: Any, key: Any) -> str:
    return str(device.get_info(key)) if device.supports(key) else ""


class RealSenseReader:
    """Frames of one `.db3`/`.bag` recording with depth aligned to colour (see module doc)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.unpaired_color = 0  # colour frames that got no depth partner
        self.unpaired_depth = 0
        self._info: CameraInfo | None = None
        self._aligner: DepthAligner | None = None
        self._depth_units = 0.001
        self._frames: Generator[RealSenseFrame, None, None] | None = None
        self._first: RealSenseFrame | None = None

    def __enter__(self) -> RealSenseReader:
        self._open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def info(self) -> CameraInfo:
        if self._info is None:
            self._open()
        assert self._info is not None
        return self._info

    def _open(self) -> None:
        if self._info is not None:
            return
        if not self.path.is_file():
            raise EpisodeDataError(f"{self.path}: no such file", path=str(self.path))
        import pyrealsense2 as rs  # the vendor SDK loads only when a recording is read

        try:
            device = rs.context().load_device(str(self.path))
            profiles = {
                p.stream_type().name: p
                for s in device.query_sensors()
                for p in s.get_stream_profiles()
            }
        except RuntimeError as exc:
            raise EpisodeDataError(
                f"{self.path}: the RealSense SDK cannot open it: {exc}", path=str(self.path)
            ) from exc
        if "color" not in profiles:
            empty = self.path.suffix in COUNTED_SUFFIXES and not any(
                count_container_frames(self.path).values()
            )
            problem = "holds no frames" if empty else "has no colour stream"
            raise EpisodeDataError(f"{self.path}: the recording {problem}", path=str(self.path))
        color = profiles["color"]
        color_intrinsics = _intrinsics(color)
        if "depth" in profiles:
            depth = profiles["depth"]
            extrinsics = Extrinsics.from_realsense(depth.get_extrinsics_to(color))
            self._depth_units = self._read_depth_units(rs, device)
            self._aligner = DepthAligner(
                _intrinsics(depth), color_intrinsics, extrinsics, self._depth_units
            )
        # The first frame tells which clock the timestamps are on; it is kept for frames().
        self._frames = self._read_frames(has_depth="depth" in profiles)
        self._first = next(self._frames, None)
        if self._first is None:
            raise EpisodeDataError(
                f"{self.path}: the recording holds no frames", path=str(self.path)
            )
        clock: ClockKind = "host" if self._first.timestamp_domain in _HOST_DOMAINS else "hardware"
        counted = self.path.suffix in COUNTED_SUFFIXES
        expected = count_container_frames(self.path).get("color") if counted else None
        self._info = CameraInfo(
            model=_device_info(rs, device, rs.camera_info.name),
            serial=_device_info(rs, device, rs.camera_info.serial_number),
            fps=float(color.fps()),
            clock=clock,
            color=color_intrinsics,
            has_depth=self._aligner is not None,
            expected_frames=expected,
            extra={
                "depth_units_m": self._depth_units,
                "timestamp_domain": self._first.timestamp_domain,
            },
        )

    def _read_frames(self, has_depth: bool) -> Generator[RealSenseFrame, None, None]:
        """Colour and depth frames in timestamp order: from the container where it stores
        them as PNG, from the SDK's playback otherwise (see the module doc)."""
        wanted = ("color", "depth") if has_depth else ("color",)
        stored = png_streams(self.path)
        sources = [read_container_frames(self.path, s) for s in wanted if s in stored]
        played = tuple(s for s in wanted if s not in stored)
        if played:
            sources.append(read_realsense_frames(self.path, streams=played))
        try:
            yield from heapq.merge(*sources, key=lambda frame: frame.timestamp_ms)
        finally:
            for source in sources:
                source.close()  # stops an SDK playback when the reader is closed early

    @staticmethod
    def _read_depth_units(rs: Any, device: Any) -> float:
        for sensor in device.query_sensors():
            if sensor.supports(rs.option.depth_units):
                return float(str(np.float32(sensor.get_option(rs.option.depth_units))))
        return 0.001  # the D400 default

    def frames(self) -> Iterator[CameraFrame]:
        self._open()
        assert self._frames is not None and self._first is not None
        half_ms = 500.0 / self.info.fps
        colors: deque[RealSenseFrame] = deque()
        depths: deque[RealSenseFrame] = deque()

        def pairs() -> Iterator[tuple[RealSenseFrame, RealSenseFrame | None]]:
            while colors and depths:
                c, d = colors[0], depths[0]
                if abs(c.timestamp_ms - d.timestamp_ms) <= half_ms:
                    colors.popleft(), depths.popleft()
                    yield c, d
                elif d.timestamp_ms < c.timestamp_ms:
                    depths.popleft()
                    self.unpaired_depth += 1
                else:
                    colors.popleft()
                    self.unpaired_color += 1
                    yield c, None
            # Streams arrive merged by timestamp; a long run of colour means depth is gone.
            while len(colors) > _PAIRING_BACKLOG or (colors and not self.info.has_depth):
                self.unpaired_color += self.info.has_depth
                yield colors.popleft(), None

        first: list[RealSenseFrame] = [self._first]
        for frame in _chain(first, self._frames):
            (colors if frame.stream == "color" else depths).append(frame)
            for c, d in pairs():
                yield self._camera_frame(c, d)
        self.unpaired_depth += len(depths)
        self.unpaired_color += len(colors) if self.info.has_depth else 0
        for c in colors:
            yield self._camera_frame(c, None)
        if self.unpaired_color or self.unpaired_depth:  # also in the output's metadata
            logger.info(
                "%s: %d colour frames without depth, %d depth frames without colour",
                self.path,
                self.unpaired_color,
                self.unpaired_depth,
            )

    def _camera_frame(self, color: RealSenseFrame, depth: RealSenseFrame | None) -> CameraFrame:
        depth_mm: npt.NDArray[np.uint16] | None = None
        depth_png: bytes | None = None
        if depth is not None and self._aligner is not None:
            if self._depth_png_is_output(depth):
                depth_png = depth.png
            else:
                raw = depth.data if depth.data is not None else self._decode_depth(depth)
                depth_mm = self._aligner.align(raw.astype(np.uint16, copy=False))
        return CameraFrame(
            frame_number=color.frame_number,
            timestamp_ns=round(color.timestamp_ms * 1_000_000),
            pixels=None if color.data is None else color.data.astype(np.uint8, copy=False),
            depth=depth_mm,
            color_png=color.png,
            depth_png=depth_png,
        )

    def _depth_png_is_output(self, depth: RealSenseFrame) -> bool:
        """A stored depth PNG is already the output when alignment changes nothing: depth
        registered to colour, in millimetres (then `CameraFrame.depth_png` carries it)."""
        return (
            depth.png is not None
            and self._aligner is not None
            and self._aligner.is_passthrough
            and self._depth_units == MILLIMETRE
            and png_depth_size(depth.png) == (self.info.color.height, self.info.color.width)
        )

    def _decode_depth(self, depth: RealSenseFrame) -> npt.NDArray[np.uint16]:
        """The raw depth of a frame the container stores as a 16-bit PNG (cv2 releases the
        GIL, so the cameras' readers decode in parallel)."""
        try:
            image = decode_png(depth.png or b"", rgb=False)
            if image.dtype != np.uint16 or image.ndim != 2:
                raise ValueError(f"a {image.dtype} image of shape {image.shape}, not 16-bit")
        except ValueError as exc:
            raise EpisodeDataError(
                f"{self.path}: depth frame {depth.frame_number} is damaged: {exc}",
                path=str(self.path),
            ) from None
        return image.view(np.uint16)

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()  # runs the reader's finally: stops the SDK playback
            self._frames = None


def _chain(first: list[RealSenseFrame], rest: Iterator[RealSenseFrame]) -> Iterator[RealSenseFrame]:
    yield from first
    yield from rest
