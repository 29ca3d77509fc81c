"""The simulated cameras' scene: two arms drawn from their joint positions, cheaply, over a
precomputed background (colour) and a tilted table plane (depth, millimetres).

With `sensor_noise`, the background and the plane carry a real sensor's noise (colour
sigma 2, depth sigma 3 mm, 3 % of depth pixels without a return), drawn once into a small bank
of variants that frames cycle through: frames compress like real ones (a clean render
compresses far better and faster than any camera's output) at no per-frame cost."""

from __future__ import annotations

import math
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

ARM_COLOURS = ((230, 90, 40), (40, 120, 230))  # RGB, left and right arm
JOINTS_PER_ARM = 7  # six joints and a gripper
NOISE_VARIANTS = 8
COLOUR_NOISE_SIGMA = 2.0
DEPTH_NOISE_SIGMA_MM = 3.0
DEPTH_HOLE_FRACTION = 0.03


class Renderer(Protocol):
    """What a simulated camera draws from: colour (H x W x 3 RGB) and depth (H x W, mm) for
    the followers' joints (7 per arm, left first)."""

    def render(
        self, joints_rad: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]: ...


class ArmScene:
    """Two planar arms over a precomputed background; colour and depth drawn with cv2."""

    def __init__(self, width: int, height: int, seed: int, sensor_noise: bool = False) -> None:
        rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, np.newaxis]
        cols = np.linspace(0.0, 1.0, width, dtype=np.float32)[np.newaxis, :]
        tint = (seed * 37) % 60
        # A wall shading into a table; each camera (seed) gets its own tint.
        channels = (90 + tint + 80 * rows + 20 * cols, 110 + 60 * rows, 150 - 60 * rows + 30 * cols)
        self.background = np.dstack(np.broadcast_arrays(*channels)).astype(np.uint8)
        # A tilted table plane: far at the top of the image, near at the bottom.
        self.depth_plane = (1600.0 - 900.0 * rows + 80.0 * (cols - 0.5)).astype(np.uint16)
        self.bases = ((0.3 * width, 0.95 * height), (0.7 * width, 0.95 * height))
        self.links_px = (0.24 * height, 0.2 * height, 0.09 * height)
        self.thickness = max(2, width // 80)
        self._backgrounds = [self.background]
        self._planes = [self.depth_plane]
        if sensor_noise:
            self._add_noise(np.random.default_rng(seed))
        self._frames = 0

    def _add_noise(self, rng: np.random.Generator) -> None:
        colour, depth = self.background.astype(np.float32), self.depth_plane.astype(np.float32)
        self._backgrounds, self._planes = [], []
        for _ in range(NOISE_VARIANTS):
            noisy = colour + rng.normal(0.0, COLOUR_NOISE_SIGMA, colour.shape)
            self._backgrounds.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
            plane = np.rint(depth + rng.normal(0.0, DEPTH_NOISE_SIGMA_MM, depth.shape))
            plane[rng.random(depth.shape) < DEPTH_HOLE_FRACTION] = 0
            self._planes.append(plane.astype(np.uint16))

    def _arm(self, arm: int, joints: list[float]) -> list[npt.NDArray[np.int32]]:
        """The arm's links and its gripper as two polylines in pixels."""
        sign = -1.0 if arm == 1 else 1.0  # the right arm is the left one mirrored
        angle = -math.pi / 2
        x, y = self.bases[arm]
        chain = [(x, y)]
        for link_px, joint in zip(self.links_px, joints[:3], strict=True):
            angle += joint
            x, y = x + sign * link_px * math.cos(angle), y + link_px * math.sin(angle)
            chain.append((x, y))
        # The wrist joints turn and shorten the fingers; the gripper value opens them.
        wrist = angle + joints[3] + 0.5 * joints[5]
        reach = self.links_px[2] * (0.6 + 0.4 * math.cos(joints[4]))
        opening = 0.3 + 0.25 * math.tanh(abs(joints[6]))
        left, right = (
            (
                x + sign * reach * math.cos(wrist + side * opening),
                y + reach * math.sin(wrist + side * opening),
            )
            for side in (-1.0, 1.0)
        )
        gripper = [left, (x, y), right]
        return [np.array(chain, dtype=np.int32), np.array(gripper, dtype=np.int32)]

    def render(
        self, joints_rad: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]:
        """Colour (H x W x 3 RGB) and depth (H x W, mm) for the joint positions of both arms:
        the first 7 values drive the left arm, the next 7 the right; missing values are 0."""
        variant = self._frames % len(self._backgrounds)
        self._frames += 1
        color, depth = self._backgrounds[variant].copy(), self._planes[variant].copy()
        values = [float(v) for v in np.asarray(joints_rad, dtype=np.float64).reshape(-1)]
        values += [0.0] * (2 * JOINTS_PER_ARM - len(values))
        for arm in (0, 1):
            lines = self._arm(arm, values[arm * JOINTS_PER_ARM : (arm + 1) * JOINTS_PER_ARM])
            near_mm = 700 - 40 * arm
            cv2.polylines(color, lines, False, ARM_COLOURS[arm], self.thickness)
            cv2.polylines(depth, lines, False, (near_mm,), self.thickness)
            for x, y in lines[0]:
                cv2.circle(color, (int(x), int(y)), self.thickness + 2, (240, 240, 240), -1)
        return color, depth


def default_pose(elapsed_s: float) -> npt.NDArray[np.float64]:
    """A slow, smooth motion of both arms, for a sim camera without a pose source."""
    phases = np.arange(2 * JOINTS_PER_ARM, dtype=np.float64)
    pose: npt.NDArray[np.float64] = 0.4 * np.sin(2 * math.pi * 0.25 * elapsed_s + phases)
    return pose
