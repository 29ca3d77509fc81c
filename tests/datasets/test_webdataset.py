"""WebDataset shards: rd shardify's window, stride and shard size; seeded and byte-identical
on a rerun; read back by the `webdataset` package itself."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import webdataset as wds

from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.webdataset import (
    plan_samples,
    read_shard_samples,
    sample_steps,
    verify_shards,
    window,
    write_shards,
)
from raiden_platform.errors import DatasetError
from tests.datasets.conftest import ProcessedSet


def test_window_clamps_and_pads() -> None:
    options = ExportOptions(format="webdataset", past_steps=1, future_steps=3, stride=3)
    steps, left, right = window(1, 10, options)
    assert steps.tolist() == [0, 1, 4, 7, 9] and (left, right) == (1, 1)
    assert window(5, 10, options)[0].tolist() == [2, 5, 8, 9, 9]
    tight = options.model_copy(
        update={"future_steps": 2, "max_padding_left": 0, "max_padding_right": 0}
    )
    kept = {s.anchor for s in plan_samples([10], tight)}
    assert kept == {3}  # the only anchor whose whole window is inside 0..9
    assert plan_samples([10, 7], options) == plan_samples([10, 7], options)  # seeded
    other = options.model_copy(update={"seed": 1})
    assert plan_samples([10, 7], options) != plan_samples([10, 7], other)


# The webdataset package leaves its shard files for the garbage collector to close.
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_shards_are_reproducible_and_readable(processed_set: ProcessedSet, tmp_path: Path) -> None:
    episodes = [load_processed(p) for p in processed_set.processed]
    options = ExportOptions(format="webdataset", samples_per_shard=16, future_steps=5)
    digests = []
    for run in ("a", "b"):
        written = write_shards(episodes, tmp_path / run, options, {"dataset": "x", "version": 1})
        digests.append({p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                        for p in sorted((tmp_path / run).glob("shard-*.tar"))})  # fmt: skip
    assert digests[0] == digests[1] and len(digests[0]) == written.shards > 1
    assert verify_shards(tmp_path / "a") == []
    lines = (tmp_path / "a/manifest.jsonl").read_text().splitlines()
    counts = [json.loads(line)["num_sequences"] for line in lines]
    assert counts[:-1] == [16] * (len(counts) - 1) and sum(counts) == written.samples
    urls = [str(p) for p in sorted((tmp_path / "a").glob("shard-*.tar"))]
    seen = 0
    for sample in wds.WebDataset(urls, shardshuffle=False).decode():
        seen += 1
        lowdim, meta = sample["lowdim.npz"], sample["metadata.json"]
        assert lowdim["robot__actual__joint_position__left::yam"].shape == (1 + 1 + 5, 7)
        image = cv2.imdecode(np.frombuffer(sample["scene_t0.jpg"], np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (120, 160, 3)
        source = next(e for e in episodes if e.episode_id == meta["episode_id"])
        expected = source.lowdim["joints"][window(meta["anchor_timestep"], source.frames,
                                                  options)[0]]  # fmt: skip
        joints = np.concatenate([lowdim[f"robot__actual__joint_position__{side}::yam"]
                                 for side in ("left", "right")], axis=1)  # fmt: skip
        assert np.allclose(joints, expected.astype(np.float32))
    assert seen == written.samples
    (tmp_path / "a" / lines[0].split('"')[3]).with_suffix(".tar").write_bytes(b"broken")
    assert verify_shards(tmp_path / "a")


def test_no_sample_fits(processed_set: ProcessedSet, tmp_path: Path) -> None:
    episode = load_processed(processed_set.processed[0])
    options = ExportOptions(format="webdataset", future_steps=100, max_padding_right=0)
    with pytest.raises(DatasetError, match="no sample fits"):
        write_shards([episode], tmp_path / "x", options, {})
    assert not (tmp_path / "x").exists()


def test_windows_stay_inside_keep_ranges() -> None:
    options = ExportOptions(format="webdataset", past_steps=1, future_steps=3, stride=3)
    samples = plan_samples([40, 10], options, [((5, 15), (20, 40)), None])
    trimmed = [s for s in samples if s.episode == 0]
    assert {s.anchor for s in trimmed} <= set(range(5, 15)) | set(range(20, 40))
    for sample in trimmed:
        steps = sample_steps(sample, 40, options)[0]
        assert sample.start <= steps.min() and steps.max() < (sample.stop or 40)
    whole = [s.anchor for s in samples if s.episode == 1]
    assert sorted(whole) == sorted(s.anchor for s in plan_samples([10], options))


def _rot6d(rotation: np.ndarray) -> np.ndarray:
    return rotation[..., :2, :].reshape(*rotation.shape[:-2], 6)


def test_samples_carry_upstreams_end_effector_poses(
    processed_set: ProcessedSet, tmp_path: Path
) -> None:
    """rd shardify's pose keys per side (§8.1): the FK poses kinematics wrote, measured and
    commanded, and both relative to the anchor's measured pose; in stats.json too."""
    episodes = [load_processed(p) for p in processed_set.processed]
    options = ExportOptions(format="webdataset", samples_per_shard=1000, future_steps=4)
    write_shards(episodes, tmp_path, options, {})
    samples = read_shard_samples(next(tmp_path.glob("shard-*.tar")))
    assert len(samples) > 10
    by_id = {e.episode_id: e for e in episodes}
    for fields in list(samples.values())[:10]:
        meta = json.loads(fields["metadata.json"])
        episode = by_id[meta["episode_id"]]
        lowdim = np.load(io.BytesIO(fields["lowdim.npz"]))
        steps = window(meta["anchor_timestep"], episode.frames, options)[0]
        for side in ("left", "right"):
            for kind, key, joints in (("actual", "ee_pose_", "joints"),
                                      ("action", "ee_pose_cmd_", "joints_cmd")):  # fmt: skip
                poses = episode.lowdim[key + side][steps]
                name = f"robot__{kind}__poses__{side}::yam"
                assert lowdim[f"{name}__xyz"].dtype == np.float32
                assert np.allclose(lowdim[f"{name}__xyz"], poses[:, :3, 3], atol=1e-6)
                assert np.allclose(lowdim[f"{name}__rot_6d"], _rot6d(poses[:, :3, :3]), atol=1e-6)
                column = 6 if side == "left" else 13
                grip = episode.lowdim[joints][steps, column]
                assert np.allclose(lowdim[f"robot__{kind}__grippers__{side}::yam_hand"][:, 0],
                                   grip, atol=1e-6)  # fmt: skip
                anchor = episode.lowdim["ee_pose_" + side][meta["anchor_timestep"]]
                relative = np.linalg.inv(anchor) @ poses
                assert np.allclose(lowdim[f"{name}__xyz_relative"], relative[:, :3, 3], atol=1e-5)
                assert np.allclose(lowdim[f"{name}__rot_6d_relative"],
                                   _rot6d(relative[:, :3, :3]), atol=1e-5)  # fmt: skip
            at_anchor = lowdim[f"robot__actual__poses__{side}::yam__rot_6d_relative"][1]
            assert np.allclose(at_anchor, [1, 0, 0, 0, 1, 0], atol=1e-6)
        moved = lowdim["robot__action__poses__left::yam__xyz_relative"]
        assert np.abs(moved).max() > 1e-4  # commands are not the anchor's pose
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert len(stats["robot__action__poses__right::yam__rot_6d_relative"]["mean"]) == 6
    assert "past_mask" not in stats and not any(k.startswith("capture_time") for k in stats)
