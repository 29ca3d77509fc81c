"""A ZED camera through the whole pipeline: its SVO2 decoded in its own process by the FAKE
pyzed.sl (tests/fakes/pyzed; the real ZED SDK cannot be installed here)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.clocks import fit_clock
from raiden_platform.conversion import layout
from raiden_platform.conversion.pipeline import convert_episode, prepare
from tests.fixtures.episodes import RecordedEpisodes, record_episodes
from tests.fixtures.pyzed_fake import FAKES, add_zed_recording


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    return record_episodes(tmp_path_factory.mktemp("zed"), episodes=1, duration_s=1.5, cameras=1)


def test_a_zed_recording_is_converted_in_its_own_process(
    recorded: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    zed_stamps = add_zed_recording(raw)
    # The child process finds the fake where the real SDK would be installed.
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join([str(FAKES), os.environ.get("PYTHONPATH", "")])
    )
    job = prepare(raw, tmp_path / "unused")
    assert job.own_process("top") and not job.own_process("scene")
    job.abandon()
    out = tmp_path / "processed" / "0000"
    result = convert_episode(raw, out)
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    assert metadata["clocks"]["top"]["samples"] == 0  # host clock: no fit needed
    assert result.cameras["top"].missing == 0 and result.frames > 30
    cameras = {c["name"]: c for c in json.loads((out / layout.CAMERAS_FILE).read_text())["cameras"]}
    assert cameras["top"]["width"] == 672 and cameras["top"]["depth"] is True
    depth = cv2.imread(
        str(out / layout.DEPTH_DIR / "top" / layout.frame_file(0)), cv2.IMREAD_UNCHANGED
    )
    assert depth.dtype == np.uint16 and depth.shape == (376, 672)
    # Each output frame is the ZED frame taken at that grid time (within the jitter).
    raw_meta = json.loads((raw / "metadata.json").read_text())
    reference = fit_clock([tuple(s) for s in raw_meta["clock_offset_samples"]["scene"]])
    host = reference.to_host(np.load(out / layout.TIMESTAMPS_DIR / "top.npy"))
    with np.load(out / layout.LOWDIM_FILE) as lowdim:
        numbers = lowdim[layout.FRAME_INDEX_PREFIX + "top"]
    assert np.all(np.abs(host - np.array(zed_stamps)[numbers]) < 1000)  # clock round trip


def test_a_zed_reader_failure_in_the_child_is_one_line_naming_the_file(
    recorded: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    add_zed_recording(raw)
    monkeypatch.setenv("PYTHONPATH", "")  # no SDK in the child
    from raiden_platform.errors import EpisodeDataError

    with pytest.raises(EpisodeDataError) as caught:
        convert_episode(raw, tmp_path / "processed" / "0000")
    assert "top.svo2" in str(caught.value) and "ZED SDK" in str(caught.value)
    assert not (tmp_path / "processed").exists() or not any((tmp_path / "processed").iterdir())
