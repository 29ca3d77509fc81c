"""What every camera reader yields: frames on the camera's own clock, and the camera's optics.

A reader turns one native recording (`.db3`/`.bag` RealSense, `.svo2` ZED) into
`CameraFrame`s: RGB colour and, where the camera has it, depth in uint16 millimetres already
aligned to the colour image (same size, same pixel grid). Timestamps stay on the source clock;
`raiden_platform.clocks` maps them onto the episode's reference clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from raiden_platform.optics import Intrinsics

__all__ = ["CameraFrame", "CameraInfo", "CameraReader", "ClockKind", "Intrinsics"]

#: Which clock a reader's timestamps are on: the camera's own hardware clock (RealSense:
#: mapped through the recorded offset samples) or host time (the ZED SDK).
ClockKind = Literal["hardware", "host"]


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """What a reader knows about the camera once the recording is open."""

    model: str  # e.g. "Intel RealSense D435", "ZED 2i", "raiden simulated camera"
    serial: str
    fps: float
    clock: ClockKind
    color: Intrinsics
    has_depth: bool
    #: Frames the container holds, when the reader can tell without decoding (None: unknown).
    expected_frames: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CameraFrame:
    frame_number: int  # the camera's own counter; gaps are frames the camera dropped
    timestamp_ns: int  # on the clock `CameraInfo.clock` names
    pixels: npt.NDArray[np.uint8] | None  # H x W x 3 RGB; None when only `color_png` is held
    #: H x W uint16 millimetres aligned to colour, 0 = invalid; None when the frame has no
    #: depth, or when only `depth_png` is held.
    depth: npt.NDArray[np.uint16] | None
    #: The colour image as the recording stores it: an 8-bit RGB PNG, lossless, so it can be
    #: written out as is (RealSense `.db3`); None when the reader decoded it.
    color_png: bytes | None = None
    #: The same for depth, kept only when the stored PNG already is the output: 16-bit
    #: millimetres on the colour grid (depth registered to colour, 1 mm units).
    depth_png: bytes | None = None

    @property
    def color(self) -> npt.NDArray[np.uint8]:
        """H x W x 3 RGB, decoded from `color_png` when the reader kept it encoded."""
        if self.pixels is not None:
            return self.pixels
        from raiden_platform.conversion.writers import decode_png  # cv2 only when needed

        assert self.color_png is not None, "a frame holds pixels or a PNG"
        return np.ascontiguousarray(decode_png(self.color_png, rgb=True), dtype=np.uint8)

    @property
    def depth_mm(self) -> npt.NDArray[np.uint16] | None:
        """H x W uint16 millimetres (decoded from `depth_png` when the reader kept it
        encoded), or None for a frame without depth."""
        if self.depth is not None or self.depth_png is None:
            return self.depth
        from raiden_platform.conversion.writers import decode_png

        return np.asarray(decode_png(self.depth_png, rgb=False), dtype=np.uint16)

    @property
    def depth_size(self) -> tuple[int, int] | None:
        """(height, width) of the depth image without decoding it; None without depth."""
        if self.depth is not None:
            return self.depth.shape[0], self.depth.shape[1]
        if self.depth_png is None:
            return None
        from raiden_platform.conversion.writers import png_depth_size

        return png_depth_size(self.depth_png)

    @property
    def color_size(self) -> tuple[int, int]:
        """(height, width) of the colour image, without decoding it."""
        if self.pixels is not None:
            return self.pixels.shape[0], self.pixels.shape[1]
        from raiden_platform.conversion.writers import png_rgb_size

        size = png_rgb_size(self.color_png or b"")
        assert size is not None, "readers keep only 8-bit RGB PNGs encoded"
        return size


class CameraReader(Protocol):
    """One open recording. Use as a context manager; `frames()` may be iterated once."""

    @property
    def info(self) -> CameraInfo: ...

    def frames(self) -> Iterator[CameraFrame]: ...

    def close(self) -> None: ...

    def __enter__(self) -> CameraReader: ...

    def __exit__(self, *exc: object) -> None: ...
