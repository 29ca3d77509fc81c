"""Rigid transforms as 4x4 arrays: building, inverting, averaging and comparing them.
`T_a_b` (written `a_from_b`) maps coordinates in frame b to frame a."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.kinematics.poses import invert as invert  # the one rigid inverse

Transform = npt.NDArray[np.float64]


def from_rvec(rvec: npt.ArrayLike, tvec: npt.ArrayLike) -> Transform:
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    out[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return out


def to_rvec(t: Transform) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    rvec = np.asarray(cv2.Rodrigues(np.ascontiguousarray(t[:3, :3]))[0], dtype=np.float64)
    return rvec.reshape(3), t[:3, 3].copy()


def mean_transform(transforms: Sequence[Transform]) -> Transform:
    """The chordal mean: the rotation nearest the mean rotation matrix, the mean translation."""
    stack = np.asarray(transforms, dtype=np.float64)
    u, _, vt = np.linalg.svd(stack[:, :3, :3].mean(axis=0))
    rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, stack[:, :3, 3].mean(axis=0)
    return out


def rotation_deg(a: Transform, b: Transform) -> float:
    """The angle of the rotation between two transforms, degrees."""
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def translation_mm(a: Transform, b: Transform) -> float:
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1000.0)
