"""The ChArUco calibration board: its geometry, its printed image and upstream's description of
it (`charuco_config` in calibration_poses.json and calibration_results.json).

Shared by the simulated rig (which draws the board on its table) and by calibration (which
detects it), so both agree on one definition. The board frame is OpenCV's: origin at the
board's top-left outer corner, x along the first row, y down the columns, z into the board.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["DEFAULT_BOARD", "BoardSpec"]


@dataclass(frozen=True, slots=True)
class BoardSpec:
    """A ChArUco board; the defaults are upstream's `rd calibrate` board (9x9 squares of
    30 mm, 23 mm markers, DICT_6X6_250)."""

    squares_x: int = 9
    squares_y: int = 9
    square_length: float = 0.03  # metres
    marker_length: float = 0.023  # metres
    dictionary: str = "DICT_6X6_250"

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(f"a ChArUco board needs at least 3x3 squares, not "
                             f"{self.squares_x}x{self.squares_y}")  # fmt: skip
        if not 0 < self.marker_length < self.square_length:
            raise ValueError("marker_length must be positive and below square_length")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}")

    @property
    def width_m(self) -> float:
        return self.squares_x * self.square_length

    @property
    def height_m(self) -> float:
        return self.squares_y * self.square_length

    @property
    def corner_count(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_length, self.marker_length, dictionary
        )

    def corners_m(self) -> npt.NDArray[np.float64]:
        """The inner chessboard corners in the board frame (N x 3), in OpenCV's id order."""
        points = np.asarray(self.board().getChessboardCorners(), dtype=np.float64)
        return points.reshape(-1, 3)

    def image(self, px_per_m: float) -> npt.NDArray[np.uint8]:
        """The printed board, grey, `px_per_m` pixels per metre, no margin: pixel (c, r)
        covers board x in [c, c+1) / px_per_m (its centre is at (c + 0.5) / px_per_m)."""
        size = (round(self.width_m * px_per_m), round(self.height_m * px_per_m))
        image = self.board().generateImage(size, marginSize=0, borderBits=1)
        return np.asarray(image, dtype=np.uint8)

    def to_json(self) -> dict[str, Any]:
        """Upstream's `charuco_config`."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BoardSpec:
        known = {"squares_x", "squares_y", "square_length", "marker_length", "dictionary"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"charuco_config: unknown field {unknown[0]!r}")
        return cls(**data)


DEFAULT_BOARD = BoardSpec()
