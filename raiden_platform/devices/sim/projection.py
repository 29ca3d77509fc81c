"""The geometric scene: what a simulated camera at a true 6-DoF pose sees of the table, the
ChArUco board on it and the arms, with a pinhole projection (cv2) and depth from the same
geometry (millimetres along the optical axis).

Cost is what decides the design, since three cameras render 30 frames a second beside the
100 Hz loops on two cores:
- a camera that does not move (a scene camera) renders its table and board once, at full
  quality, and per frame only copies that and draws the arms over it;
- a moving camera (a wrist camera) gets the table plane's depth from one affine expression
  (for a plane, 1/z is affine in the pixel coordinates), and warps the board (a homography)
  only inside the board's bounding box, from a texture of about the resolution it is seen at.
With `sensor_noise`, the same noise as the planar scene (scene.py) is added from a bank of
precomputed variants.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.devices.sim.scene import (
    ARM_COLOURS,
    COLOUR_NOISE_SIGMA,
    DEPTH_HOLE_FRACTION,
    DEPTH_NOISE_SIGMA_MM,
    JOINTS_PER_ARM,
    NOISE_VARIANTS,
)
from raiden_platform.devices.sim.world import (
    ROOM_PLANES,
    SIDES,
    RigGeometry,
    Transform,
    invert,
)

TABLE_RGB = (150, 128, 104)
WALL_RGB = (200, 205, 210)
PAPER_MARGIN_M = 0.015
TEXTURE_PX_PER_M = 2400.0  # 2.4 px per mm: a 30 mm square is 72 texture pixels
MAX_RANGE_MM = 4000.0
NEAR_M = 0.03
LINK_RADIUS_M = 0.022
STATIC_SUPERSAMPLE = 2
DEPTH_STEP = 4

Colour = npt.NDArray[np.uint8]
Depth = npt.NDArray[np.uint16]
Mask = npt.NDArray[np.uint8]
#: Where a camera is for the given joint positions of both followers (14 values).
CameraPose = Callable[[npt.NDArray[np.float64]], Transform]


def _board_texture(geometry: RigGeometry) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64]]:
    """The board on white paper (grey), and the map from texture pixels to board metres."""
    board = geometry.world.board
    ppm = TEXTURE_PX_PER_M
    margin_px = round(PAPER_MARGIN_M * ppm)
    grey = board.image(ppm)
    paper = np.full((grey.shape[0] + 2 * margin_px, grey.shape[1] + 2 * margin_px), 255, np.uint8)
    paper[margin_px : margin_px + grey.shape[0], margin_px : margin_px + grey.shape[1]] = grey
    # Texture pixel centre c sits at board x = (c + 0.5) / ppm - margin.
    offset = 0.5 / ppm - margin_px / ppm
    to_board = np.array([[1 / ppm, 0, offset], [0, 1 / ppm, offset], [0, 0, 1]])
    return paper, to_board


class GeometricScene:
    """Renders one camera. `camera_pose(joints)` gives T_world_camera for the followers'
    joints (7 per arm, left first); `static` says it never changes (a scene camera)."""

    def __init__(
        self,
        geometry: RigGeometry,
        camera_matrix: npt.NDArray[np.float64],
        size: tuple[int, int],
        camera_pose: CameraPose,
        *,
        static: bool,
        seed: int = 0,
        sensor_noise: bool = False,
        hidden_arm: str | None = None,
    ) -> None:
        """`hidden_arm`: the side a wrist camera rides on; its own links are not drawn (they
        are behind or beside it; only its fingertips would show, at the image's edge)."""
        self.geometry = geometry
        self.hidden_arm = hidden_arm
        self.k = np.asarray(camera_matrix, dtype=np.float64)
        self.width, self.height = size
        self.camera_pose = camera_pose
        self.static = static
        self._texture, to_board = _board_texture(geometry)
        self._world_from_texture = geometry.world.world_from_board() @ _lift(to_board)
        # Coarse pixel j stands for full-resolution coordinate STEP * j + (STEP - 1) / 2, the
        # sampling cv2.resize assumes, so the resized grid lands on every pixel exactly.
        step = DEPTH_STEP
        cols = np.arange(-(-self.width // step), dtype=np.float32) * step + (step - 1) / 2
        rows = np.arange(-(-self.height // step), dtype=np.float32) * step + (step - 1) / 2
        self._u_coarse, self._v_coarse = np.meshgrid(cols, rows)
        self._table = np.empty((self.height, self.width, 3), np.uint8)
        self._table[:] = TABLE_RGB
        self._wall = np.empty_like(self._table)
        self._wall[:] = WALL_RGB
        self._zeros16 = np.zeros((self.height, self.width), np.uint16)
        self._frames = 0
        rng = np.random.default_rng(seed)
        self._noise: list[tuple[npt.NDArray[np.uint8], ...]] = []
        self._noisy_backgrounds: list[tuple[npt.NDArray[np.uint8], ...]] = []
        self._depth_noise: list[tuple[npt.NDArray[np.uint16], ...]] = []
        self._holes: list[npt.NDArray[np.intp]] = []
        if sensor_noise:
            self._make_noise(rng)
        self._static: list[tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]] = []
        if static:
            self._render_static(np.zeros(2 * JOINTS_PER_ARM))

    # --- noise ------------------------------------------------------------------------------

    def _make_noise(self, rng: np.random.Generator) -> None:
        shape = (self.height, self.width)
        for _ in range(NOISE_VARIANTS):
            colour = np.rint(rng.normal(0.0, COLOUR_NOISE_SIGMA, (*shape, 3)))
            self._noise.append((np.clip(colour, 0, 255).astype(np.uint8),
                                np.clip(-colour, 0, 255).astype(np.uint8)))  # fmt: skip
            # A moving camera's wall and table carry their noise already (no per-frame pass).
            self._noisy_backgrounds.append(tuple(
                np.clip(np.rint(plain.astype(np.float64) + colour), 0, 255).astype(np.uint8)
                for plain in (self._wall, self._table)
            ))  # fmt: skip
            depth = np.rint(rng.normal(0.0, DEPTH_NOISE_SIGMA_MM, shape))
            self._depth_noise.append((np.clip(depth, 0, None).astype(np.uint16),
                                      np.clip(-depth, 0, None).astype(np.uint16)))  # fmt: skip
            self._holes.append(np.flatnonzero(rng.random(shape) < DEPTH_HOLE_FRACTION))

    def _add_noise(self, colour: npt.NDArray[np.uint8] | None, depth: npt.NDArray[np.uint16],
                   variant: int) -> None:  # fmt: skip
        if not self._noise:
            return
        if colour is not None:
            up, down = self._noise[variant]
            cv2.add(colour, up, dst=colour)
            cv2.subtract(colour, down, dst=colour)
        valid = np.greater(depth, 0).view(np.uint8)
        d_up, d_down = self._depth_noise[variant]
        cv2.add(depth, d_up, dst=depth, mask=valid)
        cv2.subtract(depth, d_down, dst=depth, mask=valid)
        depth.reshape(-1)[self._holes[variant]] = 0

    # --- the table and the board --------------------------------------------------------------

    def _inverse_depth(self, camera_from_world: Transform, normal_world: npt.ArrayLike,
                       offset: float) -> npt.NDArray[np.float32]:  # fmt: skip
        """1/z (1/mm) on the coarse grid where each ray meets the plane n . x = offset (world);
        negative where the plane is behind the camera."""
        normal = camera_from_world[:3, :3] @ np.asarray(normal_world, dtype=np.float64)
        distance = offset + float(normal @ camera_from_world[:3, 3])
        if abs(distance) < 1e-9:
            return np.zeros(self._u_coarse.shape, np.float32)
        fx, fy, cx, cy = self.k[0, 0], self.k[1, 1], self.k[0, 2], self.k[1, 2]
        # 1/z = (n . ray) / d, ray = ((u - cx) / fx, (v - cy) / fy, 1): affine in u and v.
        a = normal[0] / fx / distance / 1000.0
        b = normal[1] / fy / distance / 1000.0
        c = (normal[2] - normal[0] * cx / fx - normal[1] * cy / fy) / distance / 1000.0
        inverse = cv2.addWeighted(self._u_coarse, a, self._v_coarse, b, c)
        return np.asarray(inverse, dtype=np.float32)

    def _table_depth(self, camera_from_world: Transform) -> tuple[Depth, Mask]:
        """Depth (mm) of what each ray meets first, the table plane z = 0 or the room's walls
        and ceiling, and where it is the table (mask)."""
        table = self._inverse_depth(camera_from_world, (0.0, 0.0, 1.0), 0.0)
        room = self._inverse_depth(camera_from_world, *ROOM_PLANES[0])
        for normal, offset in ROOM_PLANES[1:]:
            cv2.max(room, self._inverse_depth(camera_from_world, normal, offset), dst=room)
        # From inside the room the nearest plane in front is the one with the largest 1/z.
        on_table = np.greater_equal(table, room).view(np.uint8)
        inverse = cv2.max(table, room)
        # On a coarse grid, then resized: over DEPTH_STEP pixels z is affine to within 1e-5.
        # Beyond range or behind the camera: 0, which cv2.divide saturates, then no return.
        cv2.threshold(inverse, 1.0 / MAX_RANGE_MM, 0, cv2.THRESH_TOZERO, dst=inverse)
        coarse = cv2.divide(1.0, inverse, dtype=cv2.CV_16U)
        cv2.threshold(coarse, MAX_RANGE_MM, 0, cv2.THRESH_TOZERO_INV, dst=coarse)
        full = cv2.resize(coarse, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        depth: Depth = np.asarray(full, dtype=np.uint16)
        cv2.threshold(table, 1.0 / MAX_RANGE_MM, 1, cv2.THRESH_BINARY, dst=table)
        on_table &= table.astype(np.uint8)
        # Resized smoothly and cut at half, so the table's far edge is not 4-pixel steps.
        edge = cv2.resize(on_table * 255, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        seen: Mask = np.greater(edge, 127).view(np.uint8)
        return depth, seen

    def _draw_board(self, colour: npt.NDArray[np.uint8], camera_from_world: Transform,
                    scale: float = 1.0) -> None:  # fmt: skip
        camera_from_texture = camera_from_world @ self._world_from_texture
        h, w = self._texture.shape[:2]
        corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float)
        # Texture (c, r, 1) -> camera point: columns 0, 1 and 3 of camera_from_texture.
        plane = camera_from_texture[:3][:, [0, 1, 3]]
        points = (plane @ corners.T).T
        if np.any(points[:, 2] < NEAR_M):
            return  # the board is (partly) behind the camera: not drawn
        k = self.k.copy()
        k[:2] *= scale
        k[:2, 2] += (scale - 1) / 2  # pixel centres of the supersampled image
        pixels = (k @ points.T).T
        pixels = pixels[:, :2] / pixels[:, 2:]
        out_h, out_w = colour.shape[:2]
        x0, y0 = np.floor(pixels.min(axis=0)).astype(int)
        x1, y1 = np.ceil(pixels.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, out_w), min(y1, out_h)
        if x0 >= x1 or y0 >= y1:
            return
        shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], float)
        homography = shift @ k @ plane
        # Grey, a third of the work of RGB; the paper's outline masks the copy.
        grey = cv2.warpPerspective(self._texture, homography, (x1 - x0, y1 - y0),
                                   flags=cv2.INTER_LINEAR)  # fmt: skip
        mask = np.zeros(grey.shape, np.uint8)
        outline = np.rint((pixels - (x0, y0)) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, outline, 255, lineType=cv2.LINE_8, shift=4)
        roi = colour[y0:y1, x0:x1]
        cv2.copyTo(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB), mask, roi)

    def _render_static(self, joints: npt.NDArray[np.float64]) -> None:
        camera_from_world = invert(self.camera_pose(joints))
        depth, seen = self._table_depth(camera_from_world)
        s = STATIC_SUPERSAMPLE
        big = np.empty((self.height * s, self.width * s, 3), np.uint8)
        big[:] = WALL_RGB
        big_seen = cv2.resize(seen, (self.width * s, self.height * s),
                              interpolation=cv2.INTER_NEAREST)  # fmt: skip
        big[big_seen > 0] = TABLE_RGB
        self._draw_board(big, camera_from_world, scale=float(s))
        small = cv2.resize(big, (self.width, self.height), interpolation=cv2.INTER_AREA)
        colour: Colour = np.asarray(small, dtype=np.uint8)
        variants = max(len(self._noise), 1)
        for variant in range(variants):
            c, d = colour.copy(), depth.copy()
            self._add_noise(c, d, variant)
            self._static.append((c, d))

    # --- a frame ------------------------------------------------------------------------------

    def render(
        self, joints_rad: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]:
        """Colour (H x W x 3 RGB) and depth (H x W, mm) for the followers' joints (7 per arm,
        left first; missing values are 0)."""
        joints = np.zeros(2 * JOINTS_PER_ARM)
        given = np.asarray(joints_rad, dtype=np.float64).reshape(-1)[: len(joints)]
        joints[: len(given)] = given
        variant = self._frames % max(len(self._noise), 1)
        self._frames += 1
        if self.static:
            colour, depth = self._static[variant][0].copy(), self._static[variant][1].copy()
            camera_from_world = invert(self.camera_pose(joints))
        else:
            camera_from_world = invert(self.camera_pose(joints))
            depth, seen = self._table_depth(camera_from_world)
            wall, table = (self._noisy_backgrounds[variant] if self._noisy_backgrounds
                           else (self._wall, self._table))  # fmt: skip
            colour = wall.copy()
            cv2.copyTo(table, seen, colour)
            self._draw_board(colour, camera_from_world)
            self._add_noise(None, depth, variant)
        self._draw_arms(colour, depth, camera_from_world, joints)
        return colour, depth

    def _draw_arms(self, colour: Colour, depth: Depth, camera_from_world: Transform,
                   joints: npt.NDArray[np.float64]) -> None:  # fmt: skip
        per_side = {
            s: joints[i * JOINTS_PER_ARM : i * JOINTS_PER_ARM + 6]
            for i, s in enumerate(SIDES)
            if s != self.hidden_arm
        }
        for side, world in self.geometry.arm_points(per_side).items():
            index = SIDES.index(side)
            points = (camera_from_world[:3, :3] @ world.T).T + camera_from_world[:3, 3]
            pixels, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), self.k, None)
            pixels = pixels.reshape(-1, 2)
            fx = self.k[0, 0]
            for a in range(len(points) - 1):
                za, zb = points[a, 2], points[a + 1, 2]
                if min(za, zb) < NEAR_M or not np.all(np.abs(pixels[a : a + 2]) < 1e5):
                    continue
                z = (za + zb) / 2
                thickness = int(min(max(2 * LINK_RADIUS_M * fx / z, 1), 200))
                p, q2 = tuple(map(int, pixels[a])), tuple(map(int, pixels[a + 1]))
                cv2.line(colour, p, q2, ARM_COLOURS[index], thickness)
                cv2.line(depth, p, q2, (min(z * 1000.0, 65535.0),), thickness)
            for point, (x, y) in zip(points[1:], pixels[1:], strict=True):
                if point[2] >= NEAR_M and abs(x) < 1e5 and abs(y) < 1e5:
                    radius = int(min(max(LINK_RADIUS_M * fx / point[2], 1), 150))
                    cv2.circle(colour, (int(x), int(y)), radius, (240, 240, 240), -1)


def _lift(planar: npt.NDArray[np.float64]) -> Transform:
    """A 3x3 map of texture (c, r, 1) to board (x, y, 1) as a 4x4 on (c, r, 0, 1)."""
    out = np.eye(4)
    out[0, 0], out[0, 3] = planar[0, 0], planar[0, 2]
    out[1, 1], out[1, 3] = planar[1, 1], planar[1, 2]
    return out


def focal_px(width: int, horizontal_fov_deg: float) -> float:
    return width / (2 * math.tan(math.radians(horizontal_fov_deg) / 2))
