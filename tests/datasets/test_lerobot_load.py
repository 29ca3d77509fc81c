"""Optional: LeRobot itself loads a release of ours. Needs a Python with `lerobot` (0.7, its
`dataset` extra: Python >= 3.12 and torch, never the project's dependencies), named by
RAIDEN_LEROBOT_PYTHON; skipped without one. For example:

    python3.12 -m venv /tmp/lerobot-venv && /tmp/lerobot-venv/bin/pip install 'lerobot[dataset]'
    RAIDEN_LEROBOT_PYTHON=/tmp/lerobot-venv/bin/python \\
        pytest -p no:xdist tests/datasets/test_lerobot_load.py

Our writer exports the fixture episodes (AV1 RGB and 12-bit HEVC depth, LeRobot's defaults);
`lerobot_load.py` runs under that Python, offline, and takes every frame through
`LeRobotDataset` with each of LeRobot's decoders; this side compares what it got with the
parquet we wrote and the processed PNGs: frames per episode, state, action, timestamps,
indices, RGB within the verifier's PSNR, depth within the quantum with 0 kept as 0.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from raiden_platform.conversion import layout
from raiden_platform.datasets import lerobot_layout as lay
from raiden_platform.datasets.features import CAPTURE_PREFIX, DEPTH_SUFFIX, IMAGE_PREFIX
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.lerobot_release import ReleaseInfo, write_release
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.verify_media import DEFAULT_MIN_PSNR_DB, psnr
from raiden_platform.datasets.video import depth_quantum_mm
from raiden_platform.recording.episode_writer import build_manifest
from tests.datasets.conftest import ProcessedSet

PYTHON = os.environ.get("RAIDEN_LEROBOT_PYTHON", "")
CHILD = Path(__file__).with_name("lerobot_load.py")
UNAVAILABLE = 3  # lerobot_load.py's exit status when the decoder cannot run here

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not PYTHON,
        reason="no Python with lerobot configured (set RAIDEN_LEROBOT_PYTHON to one: "
        "lerobot 0.7 needs Python >= 3.12 and torch, outside the project's venv)",
    ),
]


def _with_holes(source: Path, target: Path) -> Path:
    """A copy of a processed episode whose scene depth has "no return" (0) in its top rows
    and readings beyond the declared range below them (the fixture's depth has neither)."""
    shutil.copytree(source, target)
    for png in sorted((target / layout.DEPTH_DIR / "scene").glob("*.png")):
        depth: Any = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        depth[:10], depth[10:12] = 0, 9000
        cv2.imwrite(str(png), depth)
    episode_id = json.loads((target / layout.METADATA_FILE).read_text())["episode_id"]
    manifest = build_manifest(target, episode_id, complete=True)
    (target / layout.MANIFEST_FILE).write_text(manifest.model_dump_json())
    return target


@pytest.fixture(scope="module")
def release(
    processed_set: ProcessedSet, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, list[Path]]:
    """A release of the fixture episodes, one with depth holes; the wrist's depth in a 2 m
    range (a quantum of 0.49 mm, not the default 1 mm)."""
    tmp = tmp_path_factory.mktemp("lerobot-load")
    sources = [_with_holes(processed_set.processed[0], tmp / "holes"), *processed_set.processed[1:]]
    options = ExportOptions(depth_max_m={"left_wrist": 2.0})
    parts = [
        export_episode(load_processed(p), tmp / "parts" / str(i), options, f"key{i}")
        for i, p in enumerate(sources)
    ]
    ids = [str(p.meta["episode_id"]) for p in parts]
    write_release(parts, tmp / "release", ReleaseInfo("load-check", 1, "c" * 64,
                                                      "bimanual_yam", episode_ids=ids))  # fmt: skip
    return tmp / "release", sources


def _load(root: Path, backend: str, out: Path) -> tuple[dict[str, Any], Any]:
    done = subprocess.run([PYTHON, str(CHILD), str(root), str(out), backend],
                          capture_output=True, text=True, timeout=1800)  # fmt: skip
    if done.returncode == UNAVAILABLE:
        pytest.skip(f"{backend}: {done.stderr.strip().splitlines()[-1]}")
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), np.load(out)


def _ours(root: Path) -> dict[str, Any]:
    info = json.loads((root / lay.INFO_PATH).read_text())
    tables = [pq.read_table(p) for p in sorted((root / "data").rglob("*.parquet"))]
    columns = {
        name: np.concatenate([t.column(name).to_numpy(zero_copy_only=False) for t in tables])
        for name in tables[0].column_names
    }
    return {"info": info, "columns": columns}


@pytest.mark.parametrize("backend", ["pyav", "torchcodec"])
def test_lerobot_loads_every_frame(
    release: tuple[Path, list[Path]], tmp_path: Path, backend: str
) -> None:
    root, processed = release
    said, got = _load(root, backend, tmp_path / "frames.npz")
    ours = _ours(root)
    info, columns = ours["info"], ours["columns"]
    assert said["backend"] == backend and said["frames"] == info["total_frames"]
    assert said["episodes"] == info["total_episodes"] == len(processed)
    episodes = pq.read_table(root / lay.EPISODES_DIR).sort_by("episode_index").to_pylist()
    assert got["episode_lengths"].tolist() == [e["length"] for e in episodes]
    order = np.argsort(columns["index"])
    for key in ("index", "episode_index", "frame_index", "task_index"):
        assert got[key].tolist() == columns[key][order].tolist(), key
    assert np.array_equal(got["timestamp"], columns["timestamp"][order].astype(np.float32))
    for key in ("observation.state", "action", "observation.ee_pose", "action.ee_pose"):
        ours_rows = np.stack(columns[key][order]).astype(np.float32)
        assert np.array_equal(got[key], ours_rows), key
    per_episode = np.bincount(got["episode_index"]).tolist()
    assert per_episode == [e["length"] for e in episodes]

    by_id = {json.loads((p / layout.METADATA_FILE).read_text())["episode_id"]: p
             for p in processed}  # fmt: skip
    raiden = json.loads((root / lay.RAIDEN_PATH).read_text())
    sources = [by_id[e["episode_id"]] for e in raiden["episodes"]]
    video_keys = [k for k, v in info["features"].items() if v["dtype"] == "video"]
    assert sorted(video_keys) == sorted(said["video_keys"])
    worst, holes = float("inf"), 0
    for key in video_keys:
        is_depth = key.endswith(DEPTH_SUFFIX)
        camera = key.removeprefix(IMAGE_PREFIX).removesuffix(DEPTH_SUFFIX if is_depth else "")
        frames = got[key]
        assert len(frames) == info["total_frames"], key
        for row in range(len(frames)):
            source = sources[int(got["episode_index"][row])]
            times = np.load(source / layout.TIMESTAMPS_DIR / f"{camera}.npy")
            slot = int(np.searchsorted(times, columns[CAPTURE_PREFIX + camera][order][row]))
            if is_depth:
                png: Any = cv2.imread(
                    str(source / layout.DEPTH_DIR / camera / layout.frame_file(slot)),
                    cv2.IMREAD_UNCHANGED,
                )
                limit_mm = info["features"][key]["info"]["video.depth_max"] * 1000
                mm = np.asarray(frames[row]).reshape(png.shape)  # asked for in millimetres
                expected = np.minimum(png, limit_mm)
                assert np.abs(mm - expected).max() <= depth_quantum_mm(limit_mm / 1000) / 2 + 0.5
                assert np.array_equal(mm == 0, png == 0), f"{key} row {row}: 0 not kept"
                holes += int((png == 0).sum())
            else:
                bgr: Any = cv2.imread(
                    str(source / layout.RGB_DIR / camera / layout.frame_file(slot))
                )
                image = np.asarray(frames[row])
                rgb = np.transpose(image, (1, 2, 0)) if image.shape[0] == 3 else image
                worst = min(worst, psnr(np.ascontiguousarray(bgr[..., ::-1]), rgb))
    assert worst >= DEFAULT_MIN_PSNR_DB
    assert holes > 0  # "no return" was in what LeRobot read, and came back as 0
