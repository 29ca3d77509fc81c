"""The LeRobot v3.0 writer on processed episodes from the simulated rig, checked by our
verifier and by the independent reader of `lerobot_fixture`; and the verifier on a dataset
the independent writer made."""

from __future__ import annotations

import contextlib
import errno
import io
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from raiden_platform.conversion import layout
from raiden_platform.datasets import lerobot_release, parts
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.lerobot_release import ReleaseInfo, write_release
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.timeline import build_timeline
from raiden_platform.datasets.verify import verify_dataset
from raiden_platform.datasets.verify_media import check_against_processed
from raiden_platform.datasets.video import codes_to_mm, depth_codes
from raiden_platform.errors import DatasetError
from raiden_platform.recording.episode_writer import build_manifest
from tests.conversion.test_readme_example import _example
from tests.datasets.conftest import ProcessedSet
from tests.datasets.lerobot_fixture import FixtureOptions, read_episode, write_fixture


def _by_id(paths: list[Path]) -> dict[str, Path]:
    return {json.loads((p / layout.METADATA_FILE).read_text())["episode_id"]: p for p in paths}


def _distinct(values: np.ndarray) -> np.ndarray:
    """The rows with each run of repeats (filled rows) collapsed to one."""
    flat = values.reshape(len(values), -1)
    keep = np.r_[True, np.any(flat[1:] != flat[:-1], axis=1)]
    return values[keep]


def _release(sources: list[Path], tmp: Path, options: ExportOptions, **info: int) -> Path:
    built = [
        export_episode(load_processed(p), tmp / "parts" / str(i), options, f"key{i}")
        for i, p in enumerate(sources)
    ]
    target = tmp / "release"
    write_release(built, target, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam", **info))
    return target


def test_release_verifies_and_reads_back(processed_set: ProcessedSet, tmp_path: Path) -> None:
    root = _release(processed_set.processed, tmp_path, ExportOptions())
    report = verify_dataset(root)
    check_against_processed(report, root, _by_id(processed_set.processed).get)
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    scene = info["features"]["observation.images.scene"]["info"]
    assert (scene["video.codec"], scene["video.pix_fmt"]) == ("av1", "yuv420p")
    depth = info["features"]["observation.images.scene_depth"]["info"]
    assert (depth["video.codec"], depth["video.pix_fmt"], depth["is_depth_map"]) == (
        "hevc",
        "gray12le",
        True,
    )
    assert depth["video.depth_min"] == 0.0 and depth["video.depth_max"] == 4.095
    # Kinematics' grasp-site poses (converter 1.3) are features of every release.
    assert info["features"]["observation.ee_pose"]["shape"] == [26]
    assert info["features"]["action.ee_pose"]["shape"] == [26]
    # The independent reader finds each episode through the offsets alone.
    for position, source in enumerate(processed_set.processed):
        episode = read_episode(root, position)
        with np.load(source / layout.LOWDIM_FILE) as lowdim:
            joints, grid = lowdim["joints"], lowdim["timestamps"]
        rows = episode["rows"]
        state = np.stack(rows["observation.state"].to_numpy())
        assert len(rows) >= len(grid)  # a slot the rig dropped is a filled row
        assert np.array_equal(_distinct(state), joints.astype(np.float32))
        times = np.load(source / layout.TIMESTAMPS_DIR / "scene.npy")
        shown = _distinct(rows["observation.capture_time_ns.scene"].to_numpy())
        assert np.array_equal(shown, times[times >= 0])
        codes = episode["videos"]["observation.images.scene_depth"]
        png = cv2.imread(str(source / "depth/scene/000003.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(codes_to_mm(codes[3], 4.095), np.minimum(png, 4095))
        assert episode["task"] == "do pick_cube"
    stats = json.loads((root / "meta/stats.json").read_text())
    assert np.asarray(stats["observation.images.scene"]["mean"]).shape == (3, 1, 1)
    assert np.asarray(stats["observation.state"]["q99"]).shape == (14,)
    assert stats["index"]["count"] == [info["total_frames"]]


def test_verifier_on_an_independent_dataset(tmp_path: Path) -> None:
    assert verify_dataset(write_fixture(tmp_path / "good")).passed
    faults = {
        "wrong_total_frames": "info_totals",
        "skip_episode_index": "episode_ranges",
        "bad_timestamp": "episode_rows",
        "drop_video_frame": "video_frames",
        "undeclared_task": "episode_rows",
        "wrong_pix_fmt_info": "video_format",
    }
    for fault, check in faults.items():
        root = write_fixture(tmp_path / fault, FixtureOptions(**{fault: True}))
        assert [c.name for c in verify_dataset(root).failed()] == [check], fault
        # Incremental, every episode trusted (nothing decoded): still caught.
        assert [c.name for c in verify_dataset(root, deep=set()).failed()] == [check], fault


def test_files_roll_over_by_size(
    processed_set: ProcessedSet,
    h264_parts: list[parts.EpisodePart],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(lerobot_release, "MB", 10_000)  # "1 MB" is 10 kB: every file rolls
    sources = h264_parts * 2  # six episodes
    root = tmp_path / "release"
    write_release(sources, root, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam",
                                             data_files_size_in_mb=1, video_files_size_in_mb=1,
                                             chunks_size=2))  # fmt: skip
    assert len(list((root / "data").glob("*/*.parquet"))) > 2
    assert len(list((root / "data").glob("chunk-*"))) > 1
    assert len(list((root / "videos/observation.images.scene").glob("*/*.mp4"))) > 2
    report = verify_dataset(root)
    check_against_processed(report, root, _by_id(processed_set.processed).get)
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    tables = [pq.read_table(p) for p in sorted((root / "meta/episodes").glob("*/*.parquet"))]
    assert len(tables) > 1 and sum(t.num_rows for t in tables) == len(sources)
    fifth = read_episode(root, 4)
    assert fifth["videos"]["observation.images.scene"].shape[0] == len(fifth["rows"]) > 10
    # Incremental: only the last episode decoded and compared, the others counted by packet.
    report = verify_dataset(root, deep={5})
    check_against_processed(report, root, _by_id(processed_set.processed).get, deep={5})
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    details = {c.name: c.detail for c in report.checks}
    assert "counted by packet" in details["video_frames"] and "1 of 6" in details["rgb_psnr"]
    video = sorted((root / "videos/observation.images.scene").glob("*/*.mp4"))[0]
    video.write_bytes(video.read_bytes()[:-1] + b"x")  # a trusted episode's file, changed
    assert [c.name for c in verify_dataset(root, deep={5}).failed()] == ["manifest"]


def test_depth_zero_survives(processed_set: ProcessedSet, tmp_path: Path) -> None:
    source = tmp_path / "episode"
    shutil.copytree(processed_set.processed[0], source)
    for png in sorted((source / "depth/scene").glob("*.png")):
        depth = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        depth[:10] = 0  # no return
        depth[10:12] = 9000  # beyond the declared range
        cv2.imwrite(str(png), depth)
    manifest = build_manifest(
        source, json.loads((source / "metadata.json").read_text())["episode_id"], complete=True
    )
    (source / layout.MANIFEST_FILE).write_text(manifest.model_dump_json())
    root = _release([source], tmp_path, ExportOptions(vcodec="h264", crf=23))
    report = verify_dataset(root)
    check_against_processed(report, root, _by_id([source]).get)
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    codes = read_episode(root, 0)["videos"]["observation.images.scene_depth"]
    assert (codes[:, :10] == 0).all() and (codes[:, 10:12] == 4095).all()
    assert (codes[:, 12:] > 0).all()


def test_depth_codes_keep_zero_apart() -> None:
    mm = np.array([0, 1, 2, 4095, 4096, 65535], np.uint16)
    assert depth_codes(mm, 4.095).tolist() == [0, 1, 2, 4095, 4095, 4095]
    coarse = depth_codes(mm, 8.19)  # 2 mm per code: 1 mm is still not "no return"
    assert coarse.tolist()[:3] == [0, 1, 1]
    assert codes_to_mm(coarse, 8.19).tolist()[:3] == [0, 2, 2]


def test_bad_input_leaves_nothing(
    processed_set: ProcessedSet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = tmp_path / "episode"
    shutil.copytree(processed_set.processed[0], source)
    png = source / "rgb/scene/000002.png"
    png.write_bytes(png.read_bytes()[:-1] + b"x")  # same size, other bytes
    with pytest.raises(DatasetError, match=r"rgb/scene/000002\.png does not match its SHA-256"):
        load_processed(source)
    (source / "rgb/scene/000003.png").unlink()
    with pytest.raises(DatasetError, match=r"000002.png does not match .* \(and 1 more\)"):
        load_processed(source)
    episode = load_processed(processed_set.processed[0])
    with pytest.raises(DatasetError, match="no 'nope' encoder"):
        from raiden_platform.datasets.video import require_encoder

        require_encoder("nope")

    def full_disk(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(parts, "write_manifest", full_disk)
    monkeypatch.setattr("raiden_platform.datasets.lerobot_episode.write_manifest", full_disk)
    with pytest.raises(DatasetError, match="no space left"):
        export_episode(episode, tmp_path / "parts/p", ExportOptions(vcodec="h264", crf=23), "k")
    assert not (tmp_path / "parts").exists() or not any((tmp_path / "parts").iterdir())


def test_the_docs_example_reads_a_release(
    h264_parts: list[parts.EpisodePart], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "out/picks/v1"
    write_release(h264_parts[:1], root, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam"))
    monkeypatch.chdir(tmp_path)
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        exec(compile(_example("load-release"), "docs/datasets.md", "exec"), {})
    assert output.getvalue().split() == ["30", "1", "True", "True"]


def test_keep_ranges_trim_the_export(processed_set: ProcessedSet, tmp_path: Path) -> None:
    source = max(processed_set.processed, key=lambda p: len(np.load(p / "lowdim.npz")["joints"]))
    with np.load(source / layout.LOWDIM_FILE) as lowdim:
        joints, grid = lowdim["joints"], lowdim["timestamps"]
    n = len(grid)
    keep = ((1, n // 2), (n // 2 + 2, n))  # two frames cut out of the middle
    kept = np.r_[1 : n // 2, n // 2 + 2 : n]
    part = export_episode(load_processed(source), tmp_path / "part",
                          ExportOptions(vcodec="h264", crf=23), "k", keep_ranges=keep)  # fmt: skip
    assert part.meta["source_frames"] == len(kept)
    assert part.meta["keep_ranges"] == [list(r) for r in keep]
    root = tmp_path / "release"
    write_release([part], root, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam"))
    report = verify_dataset(root)
    check_against_processed(report, root, _by_id([source]).get)
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    episode = read_episode(root, 0)
    rows = episode["rows"]
    state = np.stack(rows["observation.state"].to_numpy())
    assert np.array_equal(_distinct(state), joints[kept].astype(np.float32))
    # Each range on its own axis: the cut adds no filled rows (the gap rule's own count).
    ranges = [build_timeline(grid[a:b].astype(np.int64), 30).length for a, b in keep]
    assert len(rows) == sum(ranges) < build_timeline(grid[1:].astype(np.int64), 30).length
    times = np.load(source / layout.TIMESTAMPS_DIR / "scene.npy")[kept]
    shown = _distinct(rows["observation.capture_time_ns.scene"].to_numpy())
    assert np.array_equal(shown, times[times >= 0])
    codes = episode["videos"]["observation.images.scene_depth"]
    assert codes.shape[0] == len(rows)
    raiden = json.loads((root / "meta/raiden.json").read_text())
    assert raiden["episodes"][0]["keep_ranges"] == [list(r) for r in keep]
    with pytest.raises(DatasetError, match="keep no frame"):
        export_episode(load_processed(source), tmp_path / "none", ExportOptions(vcodec="h264"),
                       "k2", keep_ranges=((10_000, 10_001),))  # fmt: skip


def _with_lowdim(source: Path, target: Path, **arrays: np.ndarray | None) -> Path:
    """A copy of a processed episode with lowdim.npz arrays set (None: removed)."""
    shutil.copytree(source, target)
    with np.load(target / layout.LOWDIM_FILE) as npz:
        lowdim = {key: npz[key] for key in npz.files}
    for key, value in arrays.items():
        if value is None:
            lowdim.pop(key, None)
        else:
            lowdim[key] = value
    np.savez(target / layout.LOWDIM_FILE, **lowdim)
    meta = json.loads((target / "metadata.json").read_text())
    manifest = build_manifest(target, meta["episode_id"], complete=True)
    (target / layout.MANIFEST_FILE).write_text(manifest.model_dump_json())
    return target


def test_end_effector_poses_are_features(processed_set: ProcessedSet, tmp_path: Path) -> None:
    first, second = processed_set.processed[:2]
    frames = len(np.load(first / layout.LOWDIM_FILE)["timestamps"])
    poses = np.random.default_rng(0).normal(size=(frames, 26))
    posed = _with_lowdim(first, tmp_path / "posed", actual_poses=poses, action=poses + 1)
    bare = _with_lowdim(second, tmp_path / "bare", actual_poses=None, action=None)
    options = ExportOptions(vcodec="h264", crf=23)
    part = export_episode(load_processed(posed), tmp_path / "p0", options, "k0",
                          keep_ranges=((0, 6),))  # fmt: skip
    root = tmp_path / "release"
    write_release([part], root, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam"))
    assert verify_dataset(root).passed
    info = json.loads((root / "meta/info.json").read_text())
    feature = info["features"]["observation.ee_pose"]
    follower = info["features"]["observation.state"]["names"][0].rpartition(".")[0]
    assert feature["shape"] == [26] and feature["names"][:2] == [f"{follower}.x", f"{follower}.y"]
    assert feature["names"][12] == f"{follower}.gripper" and info["features"]["action.ee_pose"]
    rows = read_episode(root, 0)["rows"]
    got = np.stack(rows["observation.ee_pose"].to_numpy())
    assert np.allclose(_distinct(got), poses[:6].astype(np.float32))
    assert np.allclose(np.stack(rows["action.ee_pose"].to_numpy())[0], poses[0] + 1)
    # Mixed with an episode converted before kinematics: the poses are left out, not an error.
    other = export_episode(load_processed(bare), tmp_path / "p1", options, "k1",
                           keep_ranges=((0, 6),))  # fmt: skip
    mixed = tmp_path / "mixed"
    write_release([part, other], mixed, ReleaseInfo("picks", 2, "d" * 64, "bimanual_yam"))
    assert verify_dataset(mixed).passed
    features = json.loads((mixed / "meta/info.json").read_text())["features"]
    assert "observation.ee_pose" not in features and "observation.state" in features
