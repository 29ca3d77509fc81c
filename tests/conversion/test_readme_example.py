"""The docs' example for loading a processed episode runs as written."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.conversion.pipeline import convert_episode
from tests.fixtures.calibration_files import SCENE, calibrate_raw
from tests.fixtures.episodes import record_episodes

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _example(name: str) -> str:
    pattern = rf"<!-- readme-example: {name} -->\n```python\n(.*?)```"
    found = [m.group(1) for p in PAGES for m in re.finditer(pattern, p.read_text(), re.DOTALL)]
    assert len(found) == 1, f"docs example {name!r} found {len(found)} times"
    return found[0]


def test_loading_a_processed_episode_as_the_readme_shows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorded = record_episodes(tmp_path / "rec", episodes=1, duration_s=1.0)
    raw = recorded.raw_dirs[0]
    calibrate_raw(raw)  # so the example's projection runs
    convert_episode(raw, tmp_path / "data" / "processed" / "pick_cube" / "0000")
    monkeypatch.chdir(tmp_path)
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        exec(compile(_example("load-processed"), "docs/conversion.md", "exec"), {})
    words = output.getvalue().split()
    assert words[0] == "pick_cube" and int(words[1]) > 10
    assert "(120, 160, 3)" in output.getvalue() and "uint16" in output.getvalue()
    # The gripper projects where an independent projection puts it.
    found = re.search(
        r"left gripper at pixel \(([-\d.]+), ([-\d.]+)\), ([\d.]+) m", output.getvalue()
    )
    assert found, output.getvalue()
    episode = tmp_path / "data" / "processed" / "pick_cube" / "0000"
    with np.load(episode / "lowdim.npz") as lowdim:
        grasp = lowdim["ee_pose_left"][10]
    camera = json.loads((episode / "cameras.json").read_text())["cameras"][0]
    assert camera["name"] == "scene"
    point = (np.linalg.inv(SCENE) @ grasp[:, 3])[:3]
    pixel, _ = cv2.projectPoints(point[None], np.zeros(3), np.zeros(3), np.array(camera["K"]), None)
    assert np.allclose([float(found[1]), float(found[2])], pixel.ravel(), atol=0.06)
    assert abs(float(found[3]) - point[2]) < 1e-3
