"""A ZED camera through the whole pipeline: its SVO2 decoded in its own process by the FAKE
pyzed.sl (tests/fakes/pyzed; the real ZED SDK cannot be installed here)."""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.conversion import layout
from raiden_platform.conversion.clocks import fit_clock
from raiden_platform.conversion.pipeline import convert_episode, prepare
from tests.fixtures.episodes import RecordedEpisodes, record_episodes
from tests.fixtures.pyzed_fake import FAKES

SERIAL = 31234567
PERIOD_NS = round(1e9 / 30)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    return record_episodes(tmp_path_factory.mktemp("zed"), episodes=1, duration_s=1.5, cameras=1)


def _add_zed(raw: Path) -> list[int]:
    """Write a ZED recording covering the episode (host clock, on the shared trigger grid)
    and enter it in the episode's metadata and manifest, as the recorder would."""
    sys.path.insert(0, str(FAKES))
    try:
        from pyzed._svo_file import Svo2LikeWriter  # type: ignore[import-not-found]
        from pyzed.sl import SVO_COMPRESSION_MODE, Resolution  # type: ignore[import-not-found]
    finally:
        sys.path.remove(str(FAKES))
        for name in [n for n in sys.modules if n == "pyzed" or n.startswith("pyzed.")]:
            del sys.modules[name]
    metadata = json.loads((raw / "metadata.json").read_text())
    scene = fit_clock([tuple(s) for s in metadata["clock_offset_samples"]["scene"]])
    with np.load(raw / "robot_data.npz") as robot:
        start, end = (int(t) for t in scene.to_host(robot["timestamps"][[0, -1]]))
    stamps = list(range(start + (-start % PERIOD_NS), end, PERIOD_NS))
    writer = Svo2LikeWriter(str(raw / "cameras" / "top.svo2"), SERIAL, Resolution(672, 376), 30,
                            SVO_COMPRESSION_MODE.H264)  # fmt: skip
    for number, stamp in enumerate(stamps):
        writer.add_frame(stamp, number)
    writer.finish()
    metadata["cameras"].append("top")
    metadata["camera_fps"]["top"] = 30
    metadata["camera_config"]["cameras"].append(
        {"name": "top", "type": "zed", "role": "scene", "serial": str(SERIAL), "width": 672,
         "height": 376, "fps": 30, "upside_down": False}
    )  # fmt: skip
    (raw / "metadata.json").write_text(json.dumps(metadata))
    manifest = json.loads((raw / "manifest.json").read_text())
    for name in ("cameras/top.svo2", "metadata.json"):
        data = (raw / name).read_bytes()
        manifest["files"] = [f for f in manifest["files"] if f["path"] != name]
        manifest["files"].append({"path": name, "bytes": len(data),
                                  "sha256": hashlib.sha256(data).hexdigest()})  # fmt: skip
    (raw / "manifest.json").write_text(json.dumps(manifest))
    return stamps


def test_a_zed_recording_is_converted_in_its_own_process(
    recorded: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    zed_stamps = _add_zed(raw)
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
    _add_zed(raw)
    monkeypatch.setenv("PYTHONPATH", "")  # no SDK in the child
    from raiden_platform.errors import EpisodeDataError

    with pytest.raises(EpisodeDataError) as caught:
        convert_episode(raw, tmp_path / "processed" / "0000")
    assert "top.svo2" in str(caught.value) and "ZED SDK" in str(caught.value)
    assert not (tmp_path / "processed").exists() or not any((tmp_path / "processed").iterdir())
