from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import pytest

from raiden_platform.errors import ConfigError
from raiden_platform.rig import load_rig, parse_rig

REPO = Path(__file__).resolve().parents[1]
SIM = REPO / "config" / "rig.sim.toml"


@pytest.fixture
def raw() -> dict[str, Any]:
    return tomllib.loads(SIM.read_text())


def test_shipped_configs_load() -> None:
    sim = load_rig(SIM)
    assert sim.is_simulated and sim.reference_camera == "scene"
    assert [(p.side.value, p.leader.name, p.follower.name) for p in sim.pairs()] == [
        ("left", "leader_left", "follower_left"),
        ("right", "leader_right", "follower_right"),
    ]
    assert [c.role.value for c in sim.cameras] == ["scene", "left_wrist", "right_wrist"]
    example = load_rig(REPO / "config" / "rig.example.toml")
    assert not example.is_simulated
    assert {c.type for c in example.cameras} == {"zed", "realsense"}
    assert sim.describe()["arms"][0]["channel"] == "can_leader_l"


def _error(raw: dict[str, Any]) -> str:
    with pytest.raises(ConfigError) as info:
        parse_rig(raw, "rig.toml")
    return str(info.value)


def test_unknown_camera_type(raw: dict[str, Any]) -> None:
    raw["cameras"][1]["type"] = "webcam"
    message = _error(raw)
    assert "cameras[1] (left_wrist)" in message and "webcam" in message


def test_duplicate_names(raw: dict[str, Any]) -> None:
    raw["cameras"][2]["name"] = "scene"
    assert "duplicate device name 'scene'" in _error(raw)


def test_two_cameras_in_a_unique_role(raw: dict[str, Any]) -> None:
    raw["cameras"][2]["role"] = "left_wrist"
    assert "only one may" in _error(raw)


def test_missing_channel_names_the_arm(raw: dict[str, Any]) -> None:
    del raw["arms"][2]["channel"]
    message = _error(raw)
    assert message.startswith("rig.toml: arms[2] (leader_right).channel")
    assert "required" in message.lower()


def test_shared_bus(raw: dict[str, Any]) -> None:
    raw["arms"][1]["channel"] = raw["arms"][0]["channel"]
    assert "each arm needs its own bus" in _error(raw)


def test_unpaired_arm(raw: dict[str, Any]) -> None:
    raw["arms"] = raw["arms"][:3]
    assert "side 'right' needs both a leader and a follower" in _error(raw)


def test_leader_with_a_gripper(raw: dict[str, Any]) -> None:
    raw["arms"][0]["gripper_motor"] = "DM4310"
    assert "teaching handle" in _error(raw)


def test_unknown_reference_camera(raw: dict[str, Any]) -> None:
    raw["reference_camera"] = "ceiling"
    assert "reference_camera 'ceiling'" in _error(raw)


def test_typo_in_a_field(raw: dict[str, Any]) -> None:
    raw["arms"][0]["chanel"] = "x"
    assert "arms[0] (leader_left).chanel" in _error(raw)


def test_unknown_motor_model(raw: dict[str, Any]) -> None:
    bad = copy.deepcopy(raw)
    bad["arms"][1]["gripper_motor"] = "DM9999"
    assert "gripper_motor" in _error(bad)


def test_zed_resolution_must_be_real(raw: dict[str, Any]) -> None:
    raw["cameras"][0] = {
        "name": "scene",
        "type": "zed",
        "role": "scene",
        "serial": "1",
        "width": 640,
        "height": 480,
    }
    assert "a ZED records" in _error(raw)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_rig(tmp_path / "nope.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n")
    with pytest.raises(ConfigError, match="cannot read rig config"):
        load_rig(broken)


def test_sim_camera_too_small_for_its_timecode(raw: dict[str, Any]) -> None:
    raw["cameras"][0].update(width=64, height=48)
    assert "64x48 is too small" in _error(raw)


def test_a_rig_simulates_its_arms_one_way(tmp_path: Path) -> None:
    text = SIM.read_text()
    mixed = text.replace('interface = "sim_link"', 'interface = "virtual"', 1)
    path = tmp_path / "rig.toml"
    path.write_text(mixed)
    with pytest.raises(ConfigError, match="one interface, virtual or sim_link"):
        load_rig(path)


def test_each_arm_names_its_kinematic_model(raw: dict[str, Any]) -> None:
    rig = parse_rig(copy.deepcopy(raw))
    models = {a.name: (a.role.value, a.model) for a in rig.arms}
    assert models["follower_left"] == ("follower", "yam_4310_linear")  # upstream's defaults
    assert models["leader_left"] == ("leader", "yam_teaching_handle")
    raw["arms"][1]["model"] = "yam"
    assert parse_rig(copy.deepcopy(raw)).arms[1].model == "yam"
    raw["arms"][1]["model"] = "yam_9000"
    message = _error(raw)
    assert message.startswith("rig.toml: arms[1] (follower_left)")
    assert "unknown arm model 'yam_9000'" in message
