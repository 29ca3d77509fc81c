"""An episode whose camera is a ROS1 `.bag` recorded by pyrealsense2 2.56.5 (as an older SDK
leaves it; tests/fixtures/old_bag) through conversion and validation, with the installed SDK."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.conversion import layout
from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
from tests.fixtures.episodes import RecordedEpisodes, record_episodes
from tests.fixtures.realsense_bag import old_bag_sidecar, sha256_of, use_old_bag

pytest.importorskip("pyrealsense2")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    return record_episodes(tmp_path_factory.mktemp("bag"), episodes=1, duration_s=1.0, cameras=1)


def _png(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image


def test_an_episode_recorded_as_a_bag_converts_and_validates(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    shift = use_old_bag(raw)
    assert sorted(p.name for p in (raw / "cameras").iterdir()) == ["scene.bag"]
    sidecar = old_bag_sidecar()
    expected = sidecar["frames"]
    out = tmp_path / "processed" / "0000"

    result = convert_episode(raw, out)

    # The bag is the reference camera and the robot data covers it: every frame is a slot.
    assert result.frames == len(expected) and result.cameras["scene"].missing == 0
    stamps = np.load(out / layout.TIMESTAMPS_DIR / "scene.npy")
    assert stamps.tolist() == [e["timestamp_ns"] for e in expected]
    with np.load(out / layout.LOWDIM_FILE) as lowdim, np.load(raw / "robot_data.npz") as robot:
        assert lowdim[layout.GRID_KEY].tolist() == stamps.tolist()
        numbers = lowdim[layout.FRAME_INDEX_PREFIX + "scene"].tolist()
        assert numbers == [e["frame_number"] for e in expected]
        assert robot["timestamps"][0] < stamps[0] and stamps[-1] < robot["timestamps"][-1]
    for slot, frame in enumerate(expected):
        name = layout.frame_file(slot)
        color = _png(out / layout.RGB_DIR / "scene" / name)[..., ::-1]  # cv2 reads BGR
        depth = _png(out / layout.DEPTH_DIR / "scene" / name)
        assert sha256_of(color) == frame["color_sha256"], slot
        assert depth.dtype == np.uint16 and sha256_of(depth) == frame["depth_sha256"], slot

    (camera,) = json.loads((out / layout.CAMERAS_FILE).read_text())["cameras"]
    recorded_k = sidecar["intrinsics"]["color"]
    assert (camera["width"], camera["height"]) == (recorded_k["width"], recorded_k["height"])
    assert camera["K"] == [[recorded_k["fx"], 0.0, recorded_k["ppx"]],
                           [0.0, recorded_k["fy"], recorded_k["ppy"]], [0.0, 0.0, 1.0]]  # fmt: skip
    assert camera["distortion"] == recorded_k["coeffs"]
    assert (camera["serial"], camera["model"], camera["type"]) == (
        sidecar["serial"], sidecar["model"], "realsense")  # fmt: skip
    assert camera["depth"] is True and camera["depth_units"] == "mm"
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    assert metadata["clocks"]["scene"]["offset_ns"] != 0  # the bag's own clock, fitted
    assert shift != 0 and metadata["source_gaps"]["scene"] == 0

    report = validate_episode(raw, out, ValidationThresholds())
    assert report.passed, report.summary()
    assert not report.warnings, [(c.name, c.message) for c in report.warnings]
    assert "scene.bag" in report.result("container_integrity").message
