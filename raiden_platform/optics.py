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

    @classmethod
    def from_zed(cls, left: Any) -> Intrinsics:
        """From the ZED SDK's `calibration_parameters.left_cam`: the left camera as the SDK
        delivers its images. `disto` is [k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4].
        Rectified images (what the driver records and the reader plays back) have none, which
        is the "none" model, as pyrealsense2 reports for undistorted streams: zeros under a
        distortion model's name would tell a reader there is a lens model to apply."""
        disto = tuple(float(k) for k in left.disto)
        if any(disto[5:]):  # OpenCV's 12-coefficient model uses the SDK's order
            model, coeffs = "opencv_rational_thin_prism", disto
        elif any(disto):
            model, coeffs = "brown_conrady", (disto + (0.0,) * 5)[:5]
        else:
            model, coeffs = "none", (0.0,) * 5
        return cls(int(left.image_size.width), int(left.image_size.height), float(left.fx),
                   float(left.fy), float(left.cx), float(left.cy), model, coeffs)  # fmt: skip
