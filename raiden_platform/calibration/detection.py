"""Finding the ChArUco board in one image and the board's pose in that camera (PnP)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.calibration.transforms import Transform, from_rvec
from raiden_platform.charuco import BoardSpec

#: Fewer corners than this and the pose of the board is not trusted.
MIN_CORNERS = 8


@dataclass(frozen=True, slots=True)
class BoardView:
    """The board as one camera saw it: corner ids, their pixels, and the board's pose."""

    ids: npt.NDArray[np.int32]  # (N,)
    pixels: npt.NDArray[np.float64]  # (N, 2)
    camera_from_board: Transform
    rms_px: float  # reprojection error of the PnP pose

    @property
    def corner_count(self) -> int:
        return len(self.ids)


class BoardDetector:
    """One detector per board and camera model, reused over images."""

    def __init__(
        self,
        board: BoardSpec,
        camera_matrix: npt.NDArray[np.float64],
        distortion: npt.NDArray[np.float64] | None = None,
    ) -> None:
        self.board = board
        self.camera_matrix = np.asarray(camera_matrix, dtype=np.float64)
        self.distortion = (np.zeros(5) if distortion is None
                           else np.asarray(distortion, dtype=np.float64))  # fmt: skip
        detector_params = cv2.aruco.DetectorParameters()
        detector_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        charuco_params = cv2.aruco.CharucoParameters()
        charuco_params.cameraMatrix = self.camera_matrix
        charuco_params.distCoeffs = self.distortion
        self._detector = cv2.aruco.CharucoDetector(board.board(), charuco_params,
                                                   detector_params)  # fmt: skip
        self._corners = board.corners_m()

    def detect(self, image: npt.NDArray[np.uint8]) -> BoardView | None:
        """The board in an RGB or grey image, or None if too little of it is seen."""
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        corners, ids, _, _ = self._detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CORNERS:
            return None
        found: npt.NDArray[np.int32] = np.asarray(ids, dtype=np.int32).reshape(-1)
        pixels = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        objects = self._corners[found]
        ok, rvec, tvec = cv2.solvePnP(objects, pixels, self.camera_matrix, self.distortion,
                                      flags=cv2.SOLVEPNP_IPPE)  # fmt: skip
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(objects, pixels, self.camera_matrix, self.distortion,
                                          rvec, tvec)  # fmt: skip
        camera_from_board = from_rvec(rvec, tvec)
        return BoardView(found, pixels, camera_from_board,
                         self.reprojection_rms(found, pixels, camera_from_board))  # fmt: skip

    def project(
        self, ids: npt.NDArray[np.int32], camera_from_board: Transform
    ) -> npt.NDArray[np.float64]:
        """Where the board's corners `ids` land in the image for a board pose."""
        rvec = cv2.Rodrigues(np.ascontiguousarray(camera_from_board[:3, :3]))[0]
        projected, _ = cv2.projectPoints(self._corners[ids], rvec, camera_from_board[:3, 3],
                                         self.camera_matrix, self.distortion)  # fmt: skip
        return np.asarray(projected, dtype=np.float64).reshape(-1, 2)

    def reprojection_rms(self, ids: npt.NDArray[np.int32], pixels: npt.NDArray[np.float64],
                         camera_from_board: Transform) -> float:  # fmt: skip
        errors = self.project(ids, camera_from_board) - pixels
        return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))
