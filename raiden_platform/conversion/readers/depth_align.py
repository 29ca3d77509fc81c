"""Depth aligned to the colour image, as librealsense's `rs.align(rs.stream.color)` does it.

At sensor-level playback frames arrive one at a time, not as framesets, so `rs.align` cannot
run; `DepthAligner` redoes its geometry in numpy. As in librealsense's `align_images`, each
valid depth pixel's footprint (corners (x-0.5, y-0.5) and (x+0.5, y+0.5)) is deprojected with
the depth intrinsics, moved into the colour camera by the extrinsics, projected with the
colour intrinsics and painted onto the colour grid, so upsampling leaves no holes; where
footprints overlap the nearest depth wins. The lens math is that of librealsense 2.5x's
`rs2_deproject_pixel_to_point` (iterative undistortion) and `rs2_project_point_to_pixel`, in
float32 per frame as there.

Against the `rs.align` that x86 builds of librealsense actually run (an SSE variant) this
differs by design: the SSE code ignores the colour lens model unless it is modified
Brown-Conrady and the depth model unless it is inverse Brown-Conrady, and paints footprints
only when upsampling (one pixel each otherwise). Without distortion and when upsampling the
two agree pixel for pixel on piecewise-planar scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion.frames import Intrinsics
from raiden_platform.conversion.writers import depth_to_millimetres

__all__ = ["DepthAligner", "Extrinsics", "deproject_pixels", "project_points"]

FloatArray = npt.NDArray[np.floating[Any]]

_IDENTITY_ROTATION = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_TOLERANCE = 1e-6
#: librealsense iterates its undistortion this many times ("determined empirically").
_UNDISTORT_ITERATIONS = 10
#: A footprint wider or taller than this many colour pixels comes from a point almost in the
#: colour camera's plane (z -> 0); librealsense would paint the whole rectangle, we drop it.
_MAX_FOOTPRINT_PX = 64
_CLAMP_PX = _MAX_FOOTPRINT_PX + 2
_DEPROJECT_MODELS = {"none", "brown_conrady", "inverse_brown_conrady"}
_PROJECT_MODELS = {"none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady"}


@dataclass(frozen=True, slots=True)
class Extrinsics:
    """Depth camera to colour camera: p_color = R @ p_depth + t, in metres.

    `rotation` is R row-major (R[0][0], R[0][1], ...); librealsense's `rs2_extrinsics`
    stores it column-major, which `from_realsense` transposes.
    """

    rotation: tuple[float, ...]  # 9
    translation: tuple[float, ...]  # 3, metres

    def __post_init__(self) -> None:
        if len(self.rotation) != 9 or len(self.translation) != 3:
            raise ValueError(
                f"extrinsics need 9 rotation and 3 translation values, "
                f"got {len(self.rotation)} and {len(self.translation)}"
            )
        if not all(math.isfinite(v) for v in (*self.rotation, *self.translation)):
            raise ValueError("extrinsics must be finite")

    @classmethod
    def identity(cls) -> Extrinsics:
        return cls(_IDENTITY_ROTATION, (0.0, 0.0, 0.0))

    @classmethod
    def from_realsense(cls, rs_extrinsics: Any) -> Extrinsics:
        """From a pyrealsense2 `rs.extrinsics` (`depth_profile.get_extrinsics_to(color_profile)`).

        An all-zero rotation, which is what a device that never registered extrinsics
        (e.g. a `software_device`) can report, is taken as the identity rotation: a zero
        matrix would collapse every point onto the translation.
        """
        column_major = [float(v) for v in rs_extrinsics.rotation]
        translation = tuple(float(v) for v in rs_extrinsics.translation)
        if len(column_major) != 9:
            raise ValueError(f"expected 9 rotation values, got {len(column_major)}")
        if all(v == 0.0 for v in column_major):
            return cls(_IDENTITY_ROTATION, translation)
        rotation = tuple(column_major[3 * col + row] for row in range(3) for col in range(3))
        return cls(rotation, translation)

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """R as a 3x3 array."""
        return np.array(self.rotation, dtype=np.float64).reshape(3, 3)

    def is_identity(self) -> bool:
        values = (*self.rotation, *self.translation)
        identity = (*_IDENTITY_ROTATION, 0.0, 0.0, 0.0)
        return all(abs(a - b) <= _TOLERANCE for a, b in zip(values, identity, strict=True))


def _model(intrinsics: Intrinsics) -> str:
    """The distortion model's bare name; pyrealsense2 spells it `distortion.brown_conrady`."""
    name = intrinsics.model.lower()
    for prefix in ("distortion.", "rs2_distortion_"):
        name = name.removeprefix(prefix)
    return name


def _require_model(intrinsics: Intrinsics, supported: set[str], verb: str) -> str:
    model = _model(intrinsics)
    if model not in supported:
        raise ValueError(f"cannot {verb} distortion model {intrinsics.model!r}")
    return model


def _coeffs(intrinsics: Intrinsics) -> tuple[float, float, float, float, float]:
    """(k1, k2, p1, p2, k3), zero-padded."""
    c = [float(v) for v in intrinsics.coeffs[:5]]
    c += [0.0] * (5 - len(c))
    return c[0], c[1], c[2], c[3], c[4]


def _is_distorted(intrinsics: Intrinsics) -> bool:
    return _model(intrinsics) != "none" and any(v != 0.0 for v in _coeffs(intrinsics))


def deproject_pixels(
    intrinsics: Intrinsics, u: FloatArray, v: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Pixel coordinates to normalised image coordinates (x/z, y/z), undistorting as
    `rs2_deproject_pixel_to_point` does; multiply by the depth for the 3D point."""
    model = _require_model(intrinsics, _DEPROJECT_MODELS, "deproject from")
    xo = (u - intrinsics.ppx) / intrinsics.fx
    yo = (v - intrinsics.ppy) / intrinsics.fy
    if not _is_distorted(intrinsics):
        return xo, yo
    k1, k2, p1, p2, k3 = _coeffs(intrinsics)
    x, y = xo, yo
    for _ in range(_UNDISTORT_ITERATIONS):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
        # The inverse model's tangential terms act on the radially distorted point.
        xq, yq = (x / icdist, y / icdist) if model == "inverse_brown_conrady" else (x, y)
        delta_x = 2 * p1 * xq * yq + p2 * (r2 + 2 * xq * xq)
        delta_y = 2 * p2 * xq * yq + p1 * (r2 + 2 * yq * yq)
        x = (xo - delta_x) * icdist
        y = (yo - delta_y) * icdist
    return x, y


def _distort(intrinsics: Intrinsics, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Normalised coordinates through the forward lens model of `rs2_project_point_to_pixel`.
    Runs per frame on every pixel, hence Horner form and in-place updates of temporaries."""
    model = _require_model(intrinsics, _PROJECT_MODELS, "project to")
    if not _is_distorted(intrinsics):
        return x, y
    k1, k2, p1, p2, k3 = _coeffs(intrinsics)
    r2 = x * x
    r2 += y * y
    f = k3 * r2
    f += k2
    f *= r2
    f += k1
    f *= r2
    f += 1
    xd, yd = x * f, y * f
    # Modified/inverse Brown-Conrady apply the tangential terms to the radially distorted
    # point, plain Brown-Conrady to the undistorted one.
    xt, yt = (x, y) if model == "brown_conrady" else (xd, yd)
    xy2 = 2 * xt * yt
    xd += p1 * xy2
    xd += p2 * (r2 + 2 * xt * xt)
    yd += p2 * xy2
    yd += p1 * (r2 + 2 * yt * yt)
    return xd, yd


def project_points(intrinsics: Intrinsics, points: FloatArray) -> FloatArray:
    """N x 3 points (metres, camera frame) to N x 2 pixel coordinates, as
    `rs2_project_point_to_pixel` does; points at z <= 0 give non-finite results."""
    with np.errstate(divide="ignore", invalid="ignore"):
        x = points[:, 0] / points[:, 2]
        y = points[:, 1] / points[:, 2]
        xd, yd = _distort(intrinsics, x, y)
        return np.stack(
            [xd * intrinsics.fx + intrinsics.ppx, yd * intrinsics.fy + intrinsics.ppy], axis=1
        )


def _same_intrinsics(a: Intrinsics, b: Intrinsics) -> bool:
    if (a.width, a.height) != (b.width, b.height):
        return False
    if _is_distorted(a) != _is_distorted(b) or (_is_distorted(a) and _model(a) != _model(b)):
        return False
    values_a = (a.fx, a.fy, a.ppx, a.ppy, *_coeffs(a))
    values_b = (b.fx, b.fy, b.ppx, b.ppy, *_coeffs(b))
    return all(abs(p - q) <= _TOLERANCE for p, q in zip(values_a, values_b, strict=True))


class DepthAligner:
    """Maps depth frames of one stream onto the colour grid of another; build once per
    recording (the per-pixel rays are precomputed), then call `align` per frame.

    Output values are the depth camera's own z (in mm), as `rs.align` transfers them; they
    are not re-measured along the colour camera's axis.
    """

    def __init__(
        self, depth: Intrinsics, color: Intrinsics, extrinsics: Extrinsics, depth_units_m: float
    ) -> None:
        if not depth_units_m > 0:
            raise ValueError(f"depth units must be positive, got {depth_units_m}")
        self._depth = depth
        self._color = color
        self._units_m = depth_units_m
        self._passthrough = extrinsics.is_identity() and _same_intrinsics(depth, color)
        if self._passthrough:
            return
        _require_model(depth, _DEPROJECT_MODELS, "deproject from")
        _require_model(color, _PROJECT_MODELS, "project to")
        self._color_distorted = _is_distorted(color)
        # Pixel corners form a (H+1) x (W+1) lattice; rays through it are fixed per stream, so
        # a frame only scales them by its depths.
        u = np.arange(depth.width + 1, dtype=np.float64) - 0.5
        v = np.arange(depth.height + 1, dtype=np.float64) - 0.5
        x, y = deproject_pixels(depth, *np.meshgrid(u, v))
        rays = np.einsum("ij,jhw->ihw", extrinsics.matrix, np.stack([x, y, np.ones_like(x)]))
        rays32 = rays.astype(np.float32)
        self._top_left = np.ascontiguousarray(rays32[:, :-1, :-1].reshape(3, -1))
        self._bottom_right = np.ascontiguousarray(rays32[:, 1:, 1:].reshape(3, -1))
        self._translation = tuple(np.float32(t) for t in extrinsics.translation)

    @property
    def is_passthrough(self) -> bool:
        """True when depth and colour share one grid, so aligning is only the unit change."""
        return self._passthrough

    def align(self, depth_raw: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint16]:
        """Depth (raw units) on the depth grid -> uint16 millimetres on the colour grid, 0 = no
        data, rounded (not truncated); where several depth pixels land on one colour pixel the
        nearest wins. On the pass-through path with millimetre units this is
        `depth_to_millimetres`'s view of `depth_raw`, not a copy."""
        expected = (self._depth.height, self._depth.width)
        if depth_raw.shape != expected:
            raise ValueError(f"depth frame is {depth_raw.shape}, the stream is {expected}")
        millimetres = depth_to_millimetres(depth_raw, self._units_m).ravel()
        if self._passthrough:
            return millimetres.reshape(expected)
        # Every pixel is projected, valid or not: cheaper than gathering the valid ones first.
        z_m = depth_raw.ravel().astype(np.float32) * np.float32(self._units_m)
        x0, y0 = self._project(z_m, self._top_left)
        x1, y1 = self._project(z_m, self._bottom_right)
        # Footprints are clipped to the colour image, as librealsense's SSE path does; its
        # generic path drops any footprint that crosses the border, which leaves the outermost
        # rows and columns empty about half the time.
        color = self._color
        keep = (millimetres > 0) & (x1 - x0 < _MAX_FOOTPRINT_PX) & (y1 - y0 < _MAX_FOOTPRINT_PX)
        np.maximum(x0, 0, out=x0)
        np.maximum(y0, 0, out=y0)
        np.minimum(x1, color.width - 1, out=x1)
        np.minimum(y1, color.height - 1, out=y1)
        keep &= (x0 <= x1) & (y0 <= y1)
        source = np.flatnonzero(keep)
        left, top = np.take(x0, source), np.take(y0, source)
        return self._fill_nearest(
            top.astype(np.intp) * color.width + left,
            np.take(x1, source) - left + 1,
            np.take(y1, source) - top + 1,
            np.take(millimetres, source),
        )

    def _project(
        self, z_m: npt.NDArray[np.float32], rays: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """Colour pixel indices of corners at depth `z_m` along `rays`, rounded the way
        librealsense does (`int(p + 0.5)`, truncating toward zero)."""
        tx, ty, tz = self._translation
        color = self._color
        with np.errstate(all="ignore"):  # NaN and overflow end up off the image below
            z = z_m * rays[2]
            z += tz
            np.copyto(z, np.float32(np.nan), where=z <= 0)  # behind the colour camera
            x = z_m * rays[0]
            x += tx
            x /= z
            y = z_m * rays[1]
            y += ty
            y /= z
            if self._color_distorted:
                x, y = _distort(color, x, y)
            x *= np.float32(color.fx)
            x += np.float32(color.ppx + 0.5)
            y *= np.float32(color.fy)
            y += np.float32(color.ppy + 0.5)
        # Clamp so the int cast cannot wrap; fmax also sends NaN to the lower bound. A visible
        # footprint with a clamped corner is always wider than _MAX_FOOTPRINT_PX, so dropped.
        for p, size in ((x, color.width), (y, color.height)):
            np.fmax(p, -_CLAMP_PX, out=p)
            np.fmin(p, size + _CLAMP_PX, out=p)
        return x.astype(np.int32), y.astype(np.int32)

    def _fill_nearest(
        self,
        start: npt.NDArray[np.intp],
        widths: npt.NDArray[np.int32],
        heights: npt.NDArray[np.int32],
        values: npt.NDArray[np.uint16],
    ) -> npt.NDArray[np.uint16]:
        """Paint each footprint rectangle (top-left flat index `start`) with its value, keeping
        the minimum per colour pixel."""
        stride = self._color.width
        # Store mm - 1 under a 0xFFFF "empty" sentinel: the final += 1 wraps it to 0 = no data,
        # so the full 1..65535 mm range survives without a wider buffer or an extra pass.
        out = np.full(self._color.height * stride, 0xFFFF, dtype=np.uint16)
        # Footprints come in a handful of shapes (2x2, 2x3, ...). Sorting by shape (a radix
        # sort on uint16) makes each shape a slice, so every write is one unmasked
        # minimum.at call per shape and offset; boolean masks per pass cost more than this.
        shape = ((heights - 1) * _MAX_FOOTPRINT_PX + (widths - 1)).astype(np.uint16)
        order = np.argsort(shape, kind="stable")
        shape, start = shape[order], start[order]
        shifted = values[order] - np.uint16(1)
        bounds = np.flatnonzero(np.diff(shape)) + 1
        for first, last in zip(
            np.concatenate(([0], bounds)), np.concatenate((bounds, [shape.size])), strict=True
        ):
            height, width = divmod(int(shape[first]), _MAX_FOOTPRINT_PX)
            group_start, group_values = start[first:last], shifted[first:last]
            for dy in range(height + 1):
                for dx in range(width + 1):
                    np.minimum.at(out, group_start + (dy * stride + dx), group_values)
        out += np.uint16(1)
        return out.reshape(self._color.height, stride)
