"""Real D435 recordings (`shared/fixtures/real-realsense/`, see its README), wrapped into
upstream-layout episodes: import -> convert -> validate converts what each supports or
refuses it in one line naming the file, leaving nothing behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conversion.real_realsense import (
    CAMERA,
    DEVICE_CLOCK_OFFSET_NS,
    LEROBOT_BAG,
    LIBREALSENSE_BAG,
    colour_times_ns,
    fixture_dir,
    run_episode,
    wrap_bag,
)


@pytest.fixture(scope="module")
def bags() -> Path:
    return fixture_dir()  # fails, saying where it looked, when the recordings are absent


def test_colour_without_depth_converts_and_the_checks_say_depth_is_missing(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LEROBOT_BAG
    wrap_bag(bag, tmp_path / "up", "lab_look", 0, colour_times_ns(bag))
    outcome = run_episode("lerobot", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "valid", outcome.message + outcome.output
    # Depth and colour never overlap in this recording: no frame gets depth, and the depth
    # check (a warning) says so; the five colour frames are the episode.
    assert "depth_valid_ratio: 0.0% valid depth pixels in depth/d435" in outcome.message
    processed = tmp_path / "data" / "processed" / "lab_look" / "0000"
    assert len(list((processed / "rgb" / CAMERA).glob("*.png"))) == 5
    metadata = json.loads((processed / "metadata.json").read_text())
    assert metadata["frames_without_depth"] == {CAMERA: 5} and metadata["frame_count"] == 5


def test_a_single_colour_frame_is_refused_in_one_line_leaving_nothing(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LIBREALSENSE_BAG
    wrap_bag(bag, tmp_path / "up", "office", 0, colour_times_ns(bag), DEVICE_CLOCK_OFFSET_NS)
    outcome = run_episode("librealsense", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "refused", outcome
    assert outcome.message.startswith(str(tmp_path / "up" / "office" / "0000" / "cameras"))
    assert "1 frame(s); conversion needs two or more" in outcome.message
    assert "\n" not in outcome.message and outcome.output == "" and outcome.leftovers == []


def test_a_device_clock_without_an_offset_is_refused_naming_the_metadata(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LIBREALSENSE_BAG
    wrap_bag(bag, tmp_path / "up", "office", 0, colour_times_ns(bag))
    outcome = run_episode("no-offset", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "refused" and outcome.output == "", outcome
    assert "metadata.json: no clock offset samples for camera 'd435'" in outcome.message
