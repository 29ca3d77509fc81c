"""What every camera reader yields: frames on the camera's own clock, and the camera's optics.

A reader turns one native recording (`.db3`/`.bag` RealSense, `.svo2` ZED) into
`CameraFrame`s: RGB colour and, where the camera has it, depth in uint16 millimetres already
aligned to the colour image (same size, same pixel grid). Timestamps stay on the source clock;
`conversion.clocks` maps them onto the episode's reference clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

#: Which clock a reader's timestamps are on: the camera's own hardware clock (RealSense:
#: mapped through the recorded offset samples) or host time (the ZED SDK).
ClockKind = Literal["hardware", "host"]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """A pinhole camera with lens distortion, as the SDKs describe it."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"  # e.g. "brown_conrady", "inverse_brown_conrady", "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> list[list[float]]:
        """K, the 3x3 camera matrix."""
        return [[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]]

    def rotated_180(self) -> Intrinsics:
        """The same optics seen through an image turned by 180 degrees. Pixel (u, v) moves to
        (W-1-u, H-1-v); in normalised coordinates x, y change sign, which leaves radial
        distortion alone and negates the tangential terms p1, p2."""
        coeffs = list(self.coeffs)
        if len(coeffs) >= 4:
            coeffs[2], coeffs[3] = -coeffs[2], -coeffs[3]
        return Intrinsics(self.width, self.height, self.fx, self.fy,
                          self.width - 1 - self.ppx, self.height - 1 - self.ppy,
                          self.model, tuple(coeffs))  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "K": self.matrix,
                "distortion_model": self.model, "distortion": list(self.coeffs)}  # fmt: skip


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
    color: npt.NDArray[np.uint8]  # H x W x 3, RGB
    depth_mm: npt.NDArray[np.uint16] | None  # H x W, aligned to colour; 0 = invalid


class CameraReader(Protocol):
    """One open recording. Use as a context manager; `frames()` may be iterated once."""

    @property
    def info(self) -> CameraInfo: ...

    def frames(self) -> Iterator[CameraFrame]: ...

    def close(self) -> None: ...

    def __enter__(self) -> CameraReader: ...

    def __exit__(self, *exc: object) -> None: ...
