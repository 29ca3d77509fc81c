"""Pose arithmetic and upstream's pose layout, in plain numpy (no MuJoCo).

Upstream's `action` / `actual_poses` (upstream-spec §3.3) is 26 numbers per frame:
`[l_pos3, l_rot9 (row-major), l_grip, r_pos3, r_rot9, r_grip]`, the left pose in the left
arm's base, the right pose in the right arm's base.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Poses = NDArray[np.float64]  # (N, 4, 4)
#: The MJCF site whose pose is the end effector's (upstream's).
GRASP_SITE = "grasp_site"

#: A camera mounted upside down: its image is turned 180 degrees about the optical axis.
ROT_Z_180 = np.diag([-1.0, -1.0, 1.0, 1.0])
POSE_VECTOR_DIMS = 13  # pos3 + rot9 + grip


def invert(poses: Poses) -> Poses:
    """Inverse of rigid transforms, (4, 4) or (N, 4, 4)."""
    rotation = np.swapaxes(poses[..., :3, :3], -1, -2)
    out = np.zeros_like(poses)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rotation, poses[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def pose_vectors(poses: Poses, grip: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4, 4) poses and (N,) gripper -> (N, 13) `[pos3, rot9 row-major, grip]`."""
    n = len(poses)
    return np.concatenate(
        [poses[:, :3, 3], poses[:, :3, :3].reshape(n, 9), np.asarray(grip).reshape(n, 1)], axis=1
    )


def poses_from_vectors(vectors: NDArray[np.float64]) -> tuple[Poses, NDArray[np.float64]]:
    """Inverse of `pose_vectors`: (N, 13) -> (N, 4, 4) poses and (N,) gripper."""
    n = len(vectors)
    poses = np.zeros((n, 4, 4))
    poses[:, :3, 3] = vectors[:, :3]
    poses[:, :3, :3] = vectors[:, 3:12].reshape(n, 3, 3)
    poses[:, 3, 3] = 1.0
    return poses, vectors[:, 12].copy()


def is_rigid(transform: NDArray[np.float64], tolerance: float = 1e-6) -> bool:
    """A finite 4x4 whose rotation is orthonormal and right-handed, last row [0 0 0 1]."""
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        return False
    rotation = t[:3, :3]
    return bool(
        np.allclose(rotation @ rotation.T, np.eye(3), atol=tolerance)
        and abs(np.linalg.det(rotation) - 1.0) < tolerance
        and np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=tolerance)
    )
