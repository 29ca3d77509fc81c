"""A wrist camera's hand-eye transform (camera -> grasp site) from poses where it saw the board.

Every method cv2.calibrateHandEye offers is tried; each answer is scored by what it predicts:
the board is fixed, so `base_from_grasp @ X @ camera_from_board` should be one transform for
all poses, and the board's corners projected through it should land where they were seen.
The method with the lowest reprojection error is kept, poses far off it are rejected, and the
survivors refine X and the board's pose together (Gauss-Newton on the reprojection error).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.calibration.detection import BoardDetector, BoardView
from raiden_platform.calibration.transforms import (
    Transform,
    from_rvec,
    invert,
    mean_transform,
    to_rvec,
)

METHODS = {
    "CALIB_HAND_EYE_TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "CALIB_HAND_EYE_PARK": cv2.CALIB_HAND_EYE_PARK,
    "CALIB_HAND_EYE_HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "CALIB_HAND_EYE_ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
    "CALIB_HAND_EYE_DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
MIN_POSES = 3
#: A pose is rejected when its reprojection error is this many times the median (and > 1 px).
REJECT_FACTOR = 4.0
REFINE_ITERATIONS = 8


@dataclass(frozen=True, slots=True)
class HandEye:
    grasp_from_camera: Transform
    base_from_board: Transform
    method: str
    #: Reprojection error (px RMS) of each method's answer before refinement.
    method_rms_px: dict[str, float]
    rms_px: float
    used: tuple[int, ...]  # indices into the poses given
    rejected: tuple[int, ...]


def _predict(base_from_grasp: Transform, grasp_from_camera: Transform,
             base_from_board: Transform) -> Transform:  # fmt: skip
    return invert(grasp_from_camera) @ invert(base_from_grasp) @ base_from_board


def _rms(detector: BoardDetector, views: Sequence[BoardView], grippers: Sequence[Transform],
         x: Transform, board: Transform) -> npt.NDArray[np.float64]:  # fmt: skip
    return np.array([
        detector.reprojection_rms(v.ids, v.pixels, _predict(g, x, board))
        for v, g in zip(views, grippers, strict=True)
    ])  # fmt: skip


def _board_in_base(grippers: Sequence[Transform], views: Sequence[BoardView],
                   x: Transform) -> Transform:  # fmt: skip
    return mean_transform(
        [g @ x @ v.camera_from_board for g, v in zip(grippers, views, strict=True)]
    )


Vector = npt.NDArray[np.float64]


def _residuals(detector: BoardDetector, views: Sequence[BoardView],
               grippers: Sequence[Transform], params: Vector) -> Vector:  # fmt: skip
    x, board = from_rvec(params[0:3], params[3:6]), from_rvec(params[6:9], params[9:12])
    parts = [
        (detector.project(v.ids, _predict(g, x, board)) - v.pixels).reshape(-1)
        for v, g in zip(views, grippers, strict=True)
    ]
    return np.concatenate(parts)


def refine(detector: BoardDetector, views: Sequence[BoardView], grippers: Sequence[Transform],
           x: Transform, board: Transform) -> tuple[Transform, Transform]:  # fmt: skip
    """X and the board's pose in the base that minimise the corners' reprojection error."""
    params = np.concatenate([*to_rvec(x), *to_rvec(board)])
    step = np.array([1e-6] * 3 + [1e-7] * 3 + [1e-6] * 3 + [1e-7] * 3)
    damping = 1e-3
    cost = float(np.sum(_residuals(detector, views, grippers, params) ** 2))
    for _ in range(REFINE_ITERATIONS):
        base = _residuals(detector, views, grippers, params)
        jacobian = np.empty((len(base), len(params)))
        for i in range(len(params)):
            moved = params.copy()
            moved[i] += step[i]
            jacobian[:, i] = (_residuals(detector, views, grippers, moved) - base) / step[i]
        normal = jacobian.T @ jacobian
        delta = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), -jacobian.T @ base)
        candidate = params + delta
        new_cost = float(np.sum(_residuals(detector, views, grippers, candidate) ** 2))
        if new_cost < cost:
            params, cost, damping = candidate, new_cost, damping / 3
            if np.max(np.abs(delta)) < 1e-9:
                break
        else:
            damping *= 10
    return from_rvec(params[0:3], params[3:6]), from_rvec(params[6:9], params[9:12])


def solve_hand_eye(detector: BoardDetector, views: Sequence[BoardView],
                   base_from_grasp: Sequence[Transform]) -> HandEye:  # fmt: skip
    """X = grasp_from_camera from matched (board view, gripper pose) pairs of one camera."""
    if len(views) < MIN_POSES:
        raise ValueError(f"hand-eye needs at least {MIN_POSES} poses, got {len(views)}")
    grippers = list(base_from_grasp)
    args = (
        [g[:3, :3] for g in grippers], [g[:3, 3] for g in grippers],
        [v.camera_from_board[:3, :3] for v in views], [v.camera_from_board[:3, 3] for v in views],
    )  # fmt: skip
    answers: dict[str, tuple[Transform, float]] = {}
    for name, flag in METHODS.items():
        try:
            rotation, translation = cv2.calibrateHandEye(*args, method=flag)
        except cv2.error:
            continue
        x = np.eye(4)
        x[:3, :3], x[:3, 3] = rotation, np.asarray(translation).reshape(3)
        if not np.all(np.isfinite(x)):
            continue
        board = _board_in_base(grippers, views, x)
        answers[name] = (x, float(np.sqrt(np.mean(_rms(detector, views, grippers, x, board) ** 2))))
    if not answers:
        raise ValueError("no hand-eye method found a solution")
    method = min(answers, key=lambda m: answers[m][1])
    x = answers[method][0]
    board = _board_in_base(grippers, views, x)
    per_pose = _rms(detector, views, grippers, x, board)
    limit = max(REJECT_FACTOR * float(np.median(per_pose)), 1.0)
    used = tuple(i for i, e in enumerate(per_pose) if e <= limit)
    rejected = tuple(i for i, e in enumerate(per_pose) if e > limit)
    if len(used) < MIN_POSES:
        used, rejected = tuple(range(len(views))), ()
    kept_views, kept_grippers = [views[i] for i in used], [grippers[i] for i in used]
    x, board = refine(detector, kept_views, kept_grippers, x,
                      _board_in_base(kept_grippers, kept_views, x))  # fmt: skip
    rms = float(np.sqrt(np.mean(_rms(detector, kept_views, kept_grippers, x, board) ** 2)))
    return HandEye(x, board, method, {m: a[1] for m, a in answers.items()}, rms, used, rejected)
