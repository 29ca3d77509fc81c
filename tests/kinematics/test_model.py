"""Forward kinematics from the MuJoCo model, checked against the MJCF's body chain composed
by hand in numpy (a second, independent reading of the same file)."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from numpy.typing import NDArray

from raiden_platform.errors import ConfigError
from raiden_platform.kinematics.model import ArmKinematics
from raiden_platform.kinematics.model_files import model_path


def _quat_matrix(text: str | None) -> NDArray[np.float64]:
    w, x, y, z = np.array((text or "1 0 0 0").split(), dtype=float)
    n = np.sqrt(w * w + x * x + y * y + z * z)  # MuJoCo normalises the quaternions it reads
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _frame(element: ET.Element) -> NDArray[np.float64]:
    assert not {"euler", "axisangle", "xyaxes", "zaxis"} & set(element.attrib), element.attrib
    t = np.eye(4)
    t[:3, :3] = _quat_matrix(element.get("quat"))
    t[:3, 3] = np.array((element.get("pos") or "0 0 0").split(), dtype=float)
    return t


def _about_axis(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    k = axis / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    t = np.eye(4)
    t[:3, :3] = np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew
    return t


def _by_hand(model: str, q: NDArray[np.float64], target: str, kind: str) -> NDArray[np.float64]:
    """Walk worldbody -> link_1 -> ... composing pos/quat, then each hinge about its axis."""
    root = ET.parse(model_path(model)).getroot()
    assert root.find("compiler").get("angle") == "radian"  # type: ignore[union-attr]
    node = root.find("worldbody")
    pose, joint = np.eye(4), 0
    while node is not None:
        site = next((s for s in node.findall("site") if s.get("name") == target), None)
        if kind == "site" and site is not None:
            return pose @ _frame(site)
        child = node.find("body")
        if child is None:
            break
        pose = pose @ _frame(child)
        for hinge in child.findall("joint"):
            assert (hinge.get("pos") or "0 0 0").split() == ["0", "0", "0"]
            pose = pose @ _about_axis(np.array(hinge.get("axis", "0 0 1").split(), float), q[joint])
            joint += 1
        if kind == "body" and child.get("name") == target:
            return pose
        node = child
    raise AssertionError(f"{target} not in {model}")


def _random_joints(arm: ArmKinematics, n: int, seed: int) -> NDArray[np.float64]:
    low, high = arm.joint_ranges[:, 0], arm.joint_ranges[:, 1]
    return np.random.default_rng(seed).uniform(low, high, size=(n, 6))


@pytest.mark.parametrize("model", ["yam_4310_linear", "yam"])
def test_grasp_site_matches_the_chain_composed_by_hand(model: str) -> None:
    arm = ArmKinematics.from_model(model)
    q = np.vstack([np.zeros(6), _random_joints(arm, 20, seed=1)])
    poses = arm.grasp_poses(q)
    assert poses.shape == (21, 4, 4)
    for row, angles in enumerate(q):
        expected = _by_hand(model, angles, "grasp_site", "site")
        assert np.max(np.abs(poses[row, :3, 3] - expected[:3, 3])) < 1e-9
        assert np.max(np.abs(poses[row, :3, :3] - expected[:3, :3])) < 1e-9
        assert np.array_equal(poses[row, 3], [0, 0, 0, 1])


def test_flange_and_the_leader_handle_match_by_hand() -> None:
    follower = ArmKinematics.from_model()
    q = _random_joints(follower, 10, seed=2)
    flange = follower.body_poses(q, follower.flange_body)
    leader = ArmKinematics.from_model("yam_teaching_handle")
    tcp = leader.site_poses(q, "tcp_site")
    for row, angles in enumerate(q):
        assert np.allclose(flange[row], _by_hand("yam_4310_linear", angles, "link_6", "body"),
                           atol=1e-9, rtol=0)  # fmt: skip
        assert np.allclose(tcp[row], _by_hand("yam_teaching_handle", angles, "tcp_site", "site"),
                           atol=1e-9, rtol=0)  # fmt: skip


def test_the_grasp_site_is_a_fixed_offset_from_the_flange() -> None:
    arm = ArmKinematics.from_model()
    q = _random_joints(arm, 5, seed=3)
    offset = np.linalg.inv(arm.body_poses(q, arm.flange_body)) @ arm.grasp_poses(q)
    assert np.allclose(offset, offset[0], atol=1e-12)
    assert offset[0, 2, 3] == pytest.approx(0.1347)  # the MJCF's grasp_site pos


def test_bad_requests_are_one_line_errors() -> None:
    arm = ArmKinematics.from_model()
    with pytest.raises(ConfigError, match="unknown arm model 'yam_9000'"):
        ArmKinematics.from_model("yam_9000")
    with pytest.raises(ConfigError, match="no body 'link_9'"):
        arm.body_poses(np.zeros((1, 6)), "link_9")
    with pytest.raises(ConfigError, match="no site 'grasp_site'"):
        ArmKinematics.from_model("yam_teaching_handle").grasp_poses(np.zeros((1, 6)))
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        arm.grasp_poses(np.zeros(6))
    assert arm.grasp_poses(np.zeros((0, 6))).shape == (0, 4, 4)


def test_the_models_load_without_importing_yam_common() -> None:
    code = (
        "import sys\n"
        "from raiden_platform.kinematics.model import ArmKinematics\n"
        "ArmKinematics.from_model().grasp_poses([[0.0] * 6])\n"
        "assert 'yam_common' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
