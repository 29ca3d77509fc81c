"""FAKE ZED images for tests (part of the fake `pyzed.sl`, NOT the ZED SDK).

Deterministic pictures so tests can tell frames apart: the camera frame number is drawn into
the top rows as 32 black/white cells (`frame_counter` reads it back), and the depth plane
carries the same number in its offset, so colour and depth of one frame can be matched.
"""

from __future__ import annotations

from typing import Any

import numpy as np

COUNTER_BITS = 32
COUNTER_CELL = 16  # px per bit cell, in the top COUNTER_CELL rows
DEPTH_NEAR_MM = 400.0
DEPTH_FAR_MM = 4000.0
DEPTH_BEYOND_UINT16_MM = 70_000.0  # one pixel farther than uint16 millimetres can hold


def frame_counter(image: Any) -> int:
    """The camera frame number drawn into an RGB, BGR or BGRA frame by this fake."""
    centres = image[COUNTER_CELL // 2, COUNTER_CELL // 2 :: COUNTER_CELL, 0][:COUNTER_BITS]
    return sum(1 << bit for bit, value in enumerate(centres) if value > 127)


def draw_frame(width: int, height: int, number: int) -> Any:
    """The left image as the SDK hands it out: BGRA, uint8."""
    bgra = np.empty((height, width, 4), np.uint8)
    bgra[..., 0] = (np.arange(width) % 256).astype(np.uint8)[None, :]  # blue: x ramp
    bgra[..., 1] = (np.arange(height) % 256).astype(np.uint8)[:, None]  # green: y ramp
    bgra[..., 2] = number % 256  # red: frame number
    bgra[..., 3] = 255
    for bit in range(COUNTER_BITS):
        cell = 255 if number >> bit & 1 else 0
        bgra[:COUNTER_CELL, bit * COUNTER_CELL : (bit + 1) * COUNTER_CELL, :3] = cell
    return bgra


def depth_plane(width: int, height: int, unit_per_mm: float, number: int = 0) -> Any:
    """MEASURE.DEPTH as float32 in the opened units: a left-to-right ramp (non-integer mm,
    so rounding shows), shifted by `number % 50` mm, with NaN, inf and too-far pixels."""
    depth_mm = np.linspace(DEPTH_NEAR_MM, DEPTH_FAR_MM, width, dtype=np.float32)[None, :]
    depth_mm = depth_mm.repeat(height, 0) + np.float32(number % 50)
    depth_mm[: height // 10, : width // 10] = np.nan  # occluded corner, as real depth has
    depth_mm[-1, -1] = np.inf  # too far to measure
    depth_mm[-1, -2] = DEPTH_BEYOND_UINT16_MM
    return depth_mm / np.float32(unit_per_mm)
