"""Forward kinematics of one YAM arm from its MuJoCo model (the MJCF in `yam-common`).

Poses are 4x4 homogeneous transforms, metres, in the arm's base frame (the model's world
frame). Joint vectors are the six arm joints in the driver's order (motor ids 1..6 are the
model's joint1..joint6, direction +1, zero where the motors were zeroed; see
tests/kinematics/test_conventions.py). Grippers are not part of the chain: `grasp_site` sits
on the last link.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import mujoco
import numpy as np
from numpy.typing import NDArray

from raiden_platform.errors import ConfigError
from raiden_platform.kinematics.model_files import DEFAULT_MODEL, check_model_name, model_xml
from raiden_platform.kinematics.poses import GRASP_SITE

Poses = NDArray[np.float64]  # (N, 4, 4)
#: The last link: a wrist camera's mount is fixed to it.
FLANGE_BODY = "link_6"
ARM_JOINTS = 6
_Reader = Callable[[mujoco.MjData], tuple[NDArray[np.float64], NDArray[np.float64]]]


class ArmKinematics:
    """Batched forward kinematics of one arm model. Thread-safe: each call has its own
    MjData."""

    def __init__(self, name: str, model: mujoco.MjModel) -> None:
        self.name = name
        self._model = model
        self._local = threading.local()
        hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        if len(hinges) < ARM_JOINTS:
            raise ConfigError(f"arm model {name!r} has {len(hinges)} hinge joints, not 6")
        self._qpos_index = np.array([model.jnt_qposadr[j] for j in hinges[:ARM_JOINTS]])
        self.joint_names: tuple[str, ...] = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinges[:ARM_JOINTS]
        )
        #: (6, 2) lower and upper limit of each arm joint (rad), as the model states them.
        self.joint_ranges: NDArray[np.float64] = np.array(
            [model.jnt_range[j] for j in hinges[:ARM_JOINTS]], dtype=np.float64
        )
        self.flange_body: str = FLANGE_BODY
        self.body_names: tuple[str, ...] = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)
        )
        self.site_names: tuple[str, ...] = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(model.nsite)
        )

    @classmethod
    def from_model(cls, name: str = DEFAULT_MODEL) -> ArmKinematics:
        """Load a model shipped in `yam-common`: "yam_4310_linear" (upstream's follower),
        "yam", or "yam_teaching_handle" (a leader; it has `tcp_site`, no `grasp_site`)."""
        try:
            check_model_name(name)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        return cls(name, _compiled(name))

    # --- poses -----------------------------------------------------------------------------

    def grasp_poses(self, q: NDArray[np.float64]) -> Poses:
        """(N, 6) joints -> (N, 4, 4) pose of `grasp_site` in the arm base frame."""
        return self.site_poses(q, GRASP_SITE)

    def site_poses(self, q: NDArray[np.float64], site: str) -> Poses:
        index = self._index(mujoco.mjtObj.mjOBJ_SITE, site, self.site_names)
        return self._poses(q, lambda d: (d.site_xpos[index], d.site_xmat[index]))

    def body_poses(self, q: NDArray[np.float64], body: str) -> Poses:
        """(N, 6) joints -> (N, 4, 4) pose of body `body`'s frame (e.g. the flange)."""
        index = self._index(mujoco.mjtObj.mjOBJ_BODY, body, self.body_names)
        return self._poses(q, lambda d: (d.xpos[index], d.xmat[index]))

    # --- internals -------------------------------------------------------------------------

    def _index(self, kind: mujoco.mjtObj, name: str, known: tuple[str, ...]) -> int:
        if name not in known:
            what = "site" if kind == mujoco.mjtObj.mjOBJ_SITE else "body"
            raise ConfigError(f"arm model {self.name!r} has no {what} {name!r}")
        return known.index(name)

    def _data(self) -> mujoco.MjData:
        data: mujoco.MjData | None = getattr(self._local, "data", None)
        if data is None:
            data = mujoco.MjData(self._model)
            self._local.data = data
        return data

    def _poses(self, q: NDArray[np.float64], read: _Reader) -> Poses:
        joints = np.asarray(q, dtype=np.float64)
        if joints.ndim != 2 or joints.shape[1] != ARM_JOINTS:
            raise ValueError(f"joints must be (N, {ARM_JOINTS}), not {joints.shape}")
        data = self._data()
        out = np.zeros((len(joints), 4, 4))
        out[:, 3, 3] = 1.0
        qpos = data.qpos
        for row, angles in enumerate(joints):
            qpos[self._qpos_index] = angles
            mujoco.mj_kinematics(self._model, data)
            position, rotation = read(data)
            out[row, :3, 3] = position
            out[row, :3, :3] = rotation.reshape(3, 3)
        return out


_compiled_models: dict[str, mujoco.MjModel] = {}
_compile_lock = threading.Lock()


def _compiled(name: str) -> mujoco.MjModel:
    with _compile_lock:
        if name not in _compiled_models:
            _compiled_models[name] = mujoco.MjModel.from_xml_string(model_xml(name))
        return _compiled_models[name]
