"""Pictures for the console: depth (uint16 millimetres) as a colour map over a metric range,
its legend, and thumbnails. OpenCV does the decoding, resizing and encoding."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from markupsafe import Markup

from raiden_platform.errors import InvalidNameError

THUMB_WIDTH = 160
COLORMAP = cv2.COLORMAP_TURBO
MAX_DEPTH_MM = 65535


@dataclass(frozen=True, slots=True)
class DepthRange:
    """The millimetres mapped to the colour map's two ends (nearer is blue, farther red)."""

    low_mm: int
    high_mm: int

    @classmethod
    def checked(cls, low_mm: int, high_mm: int) -> DepthRange:
        if not 0 <= low_mm < high_mm <= MAX_DEPTH_MM:
            raise InvalidNameError(f"depth range {low_mm}..{high_mm} mm is not 0 <= low < high")
        return cls(low_mm, high_mm)


def _decode(data: bytes, flags: int) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise InvalidNameError("the file is not a readable PNG")
    return image


def depth_range(png: bytes) -> DepthRange:
    """A range that fits one depth frame: its valid pixels' 2nd to 98th percentile, widened to
    whole centimetres. Taken from one frame so every frame of a camera shares the scale."""
    depth = _decode(png, cv2.IMREAD_UNCHANGED)[::2, ::2]  # a quarter of the pixels is plenty
    valid = depth[depth > 0]
    if valid.size == 0:
        return DepthRange(0, 1000)
    low, high = np.percentile(valid, [2, 98])
    low_mm = int(low // 10 * 10)
    high_mm = int(-(-high // 10) * 10)
    return DepthRange(low_mm, max(high_mm, low_mm + 10))


def colour_depth(png: bytes, scale: DepthRange, width: int | None = None) -> bytes:
    """The depth frame as a colour PNG; pixels without depth (0) are black."""
    depth = _decode(png, cv2.IMREAD_UNCHANGED)
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise InvalidNameError("the depth file is not a one-channel 16-bit PNG")
    if width is not None and depth.shape[1] > width:
        height = max(1, round(depth.shape[0] * width / depth.shape[1]))
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    span = scale.high_mm - scale.low_mm
    levels = np.clip((depth.astype(np.float32) - scale.low_mm) * (255.0 / span), 0, 255)
    coloured = cv2.applyColorMap(levels.astype(np.uint8), COLORMAP)
    coloured[depth == 0] = 0
    return _encode(coloured)


def thumbnail(png: bytes, width: int = THUMB_WIDTH) -> bytes:
    image = _decode(png, cv2.IMREAD_UNCHANGED)
    if image.shape[1] <= width:
        return png
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    return _encode(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA))


def _encode(image: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8/uint16 array
        raise InvalidNameError("cannot encode the image")
    return bytes(encoded)


def _stops(count: int = 12) -> list[str]:
    ramp = np.linspace(0, 255, count).astype(np.uint8).reshape(1, -1)
    bgr = cv2.applyColorMap(ramp, COLORMAP)[0]
    return [f"#{r:02x}{g:02x}{b:02x}" for b, g, r in bgr.tolist()]


_STOPS = _stops()


def legend_svg(scale: DepthRange, ident: str) -> Markup:
    """A colour bar with its range in metres (and the black of 'no depth')."""
    stops = "".join(
        f'<stop offset="{i / (len(_STOPS) - 1):.3f}" stop-color="{colour}"/>'
        for i, colour in enumerate(_STOPS)
    )
    low_m, mid_m, high_m = (scale.low_mm / 1000, (scale.low_mm + scale.high_mm) / 2000,
                            scale.high_mm / 1000)  # fmt: skip
    gradient = f"depth-{ident}"
    return Markup(
        f'<svg class="legend" viewBox="0 0 260 34" width="260" height="34" role="img" '
        f'aria-label="depth colour scale {low_m:.2f} to {high_m:.2f} m">'
        f'<defs><linearGradient id="{gradient}">{stops}</linearGradient></defs>'
        f'<rect x="30" y="2" width="220" height="12" fill="url(#{gradient})"/>'
        '<rect x="2" y="2" width="20" height="12" fill="#000"/>'
        '<text x="12" y="28" text-anchor="middle" class="tick">none</text>'
        f'<text x="30" y="28" class="tick">{low_m:.2f} m</text>'
        f'<text x="140" y="28" text-anchor="middle" class="tick">{mid_m:.2f} m</text>'
        f'<text x="250" y="28" text-anchor="end" class="tick">{high_m:.2f} m</text>'
        "</svg>"
    )
