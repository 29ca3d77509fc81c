"""Camera optics shared by the devices that record and the converter that reads: a pinhole
camera with lens distortion, as the vendor SDKs describe it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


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

    @classmethod
    def from_realsense(cls, sdk: Any) -> Intrinsics:
        """From pyrealsense2's `video_stream_profile.get_intrinsics()`."""
        return cls(int(sdk.width), int(sdk.height), float(sdk.fx), float(sdk.fy),
                   float(sdk.ppx), float(sdk.ppy), str(sdk.model.name),
                   tuple(float(c) for c in sdk.coeffs))  # fmt: skip
