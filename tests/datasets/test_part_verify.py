"""Each episode's export checks its own frames against its processed PNGs (so the check runs
on whichever worker exports it), records the verdict in its part, and commits no part that
fails; a release's build then compares only the episodes whose parts carry no passing
verdict, and every structural check still runs on the whole release."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from raiden_platform.datasets import lerobot_episode
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.lerobot_release import ReleaseInfo, write_release
from raiden_platform.datasets.parts import VIDEOS_DIR, load_part
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.release_verify import verify_built_release
from raiden_platform.datasets.verify import verify_dataset
from raiden_platform.datasets.verify_media import (
    check_against_processed,
    part_verified,
    still_to_compare,
    verify_part,
)
from raiden_platform.datasets.video import concatenate
from raiden_platform.errors import DatasetError
from tests.datasets.conftest import H264, ProcessedSet
from tests.datasets.test_lerobot_export import _by_id

CHECKS = {"video_frames", "depth_round_trip", "rgb_psnr"}


def test_exports_verify_their_frames_and_the_build_reads_the_verdicts(
    processed_set: ProcessedSet, tmp_path: Path
) -> None:
    sources = processed_set.processed
    built = [
        export_episode(load_processed(p), tmp_path / "parts" / str(i), H264, f"v{i}", verify=True)
        for i, p in enumerate(sources)
    ]
    for part in built:
        record = part.meta["verification"]
        assert record["passed"] and {c["name"] for c in record["checks"]} == CHECKS, record
        assert 28.0 <= record["lowest_psnr_db"] < 99.0
        assert part_verified(part.meta)
        # A build asking for a stricter PSNR than the export checked does not take it.
        assert not part_verified(part.meta, min_psnr_db=record["min_psnr_db"] + 1.0)
        listed = json.loads((part.path / "manifest.json").read_text())["files"]
        assert "part.json" in {f["path"] for f in listed}  # the verdict is in the manifest
    root = tmp_path / "release"
    write_release(built, root, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam"))
    keys = [p.export_key for p in built]
    report = verify_built_release(root, built, keys, [0, 1, 2], _by_id(sources).get)
    assert report.passed, [(c.name, c.detail) for c in report.failed()]
    assert report.first_failure() is None
    details = {c.name: c.detail for c in report.checks}
    assert "export_media" not in details  # a note, not a check that cannot fail
    assert report.notes == [
        f"3 of 3 episodes' frames checked against their processed PNGs by their own export "
        f"(frames, depth round trip, RGB PSNR >= 28.0 dB, lowest RGB PSNR "
        f"{min(p.meta['verification']['lowest_psnr_db'] for p in built):.1f} dB); "
        "0 compared here, 0 passed before"
    ]
    assert (
        "0 frames decoded" in details["video_frames"]
        and "counted by packet" in details["video_frames"]
    )
    # A part without a verdict (exported before exports verified), or with one of older
    # checks, is compared by the build itself; one a published release holds is not.
    metas = [p.meta for p in built]
    older = [metas[0], {**metas[1], "verification": None}, metas[2]]
    assert still_to_compare(older, keys, [0, 1, 2]) == {1}
    stale = {**metas[1]["verification"], "version": 0}
    assert still_to_compare([metas[0], {**metas[1], "verification": stale}, metas[2]], keys,
                            [0, 1, 2]) == {1}  # fmt: skip
    assert still_to_compare(older, keys, [0, 2]) == set()
    failed = {**metas[1]["verification"], "passed": False}
    assert still_to_compare([metas[0], {**metas[1], "verification": failed}, metas[2]], keys,
                            [0, 1, 2]) == {1}  # fmt: skip
    # A part whose part.json is another export's (a stray or misplaced part): its passing
    # verdict is that export's, so the build compares the episode itself.
    assert still_to_compare(metas, ["v0", "other", "v2"], [0, 1, 2]) == {1}
    assert still_to_compare([metas[0], {**metas[1], "export_key": "v0"}, metas[2]], keys,
                            [0, 1, 2]) == {1}  # fmt: skip
    # A verdict with a null, missing or non-numeric PSNR floor is not taken (no TypeError).
    for floor in (None, "28", True):
        odd = {**metas[1]["verification"], "min_psnr_db": floor}
        assert not part_verified({**metas[1], "verification": odd})
    missing = {k: v for k, v in metas[1]["verification"].items() if k != "min_psnr_db"}
    assert not part_verified({**metas[1], "verification": missing})
    assert not part_verified({**metas[1], "verification": ["passed"]})
    # The deep comparison still runs on the positions left to compare.
    deep = still_to_compare(older, keys, [0, 1, 2])
    report = verify_dataset(root, deep=deep)
    check_against_processed(report, root, _by_id(sources).get, deep=deep)
    assert (
        report.passed and "1 of 3 episodes" in {c.name: c.detail for c in report.checks}["rgb_psnr"]
    )


def test_an_export_that_fails_its_verification_leaves_no_part(
    processed_set: ProcessedSet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    episode = load_processed(processed_set.processed[0])
    target = tmp_path / "parts" / "part"
    with pytest.raises(DatasetError, match=r"its export failed verification: rgb_psnr: .* < 99"):
        export_episode(episode, target, H264, "k", verify=True, min_psnr_db=99.0)
    assert not target.exists() and not list(target.parent.iterdir())
    # Depth codes one quantum off in the encoder: the round trip against the PNGs finds it.
    real = lerobot_episode.depth_codes
    monkeypatch.setattr(lerobot_episode, "depth_codes", lambda mm, top: real(mm, top) + 2)
    with pytest.raises(DatasetError, match=r"failed verification: depth_round_trip: .* pixels off"):
        export_episode(episode, target, H264, "k", verify=True)
    assert not target.exists() and not list(target.parent.iterdir())
    monkeypatch.setattr(lerobot_episode, "depth_codes", real)
    # Without `verify` the same export is committed with no verdict (the build compares it).
    part = export_episode(episode, target, H264, "k", verify=False)
    assert "verification" not in part.meta and not part_verified(part.meta)
    # An export verifies unless told not to: a path that forgets the flag is still checked.
    verified = export_episode(episode, tmp_path / "default", H264, "k")
    assert verified.meta["verification"]["passed"] and part_verified(verified.meta)


def test_verify_part_counts_the_frames(processed_set: ProcessedSet, tmp_path: Path) -> None:
    source = processed_set.processed[1]
    part = export_episode(load_processed(source), tmp_path / "part", H264, "k")
    report, record = verify_part(part.path, part.meta, source)
    assert report.passed and record["passed"], [(c.name, c.detail) for c in report.failed()]
    video = part.video("observation.images.scene")
    doubled = tmp_path / "doubled.mp4"
    concatenate([video, video], doubled)
    doubled.replace(video)  # twice the frames the part's rows say
    report, record = verify_part(part.path, part.meta, source)
    assert [c.name for c in report.failed()] == ["video_frames"] and not record["passed"]
    assert f"{2 * part.length} frames decoded, length {part.length}" in report.failed()[0].detail
    assert load_part(part.path) is not None and (part.path / VIDEOS_DIR).is_dir()
    # Changed after its export (its verdict no longer holds): no release is written from it.
    with pytest.raises(DatasetError, match=r"not as exported \(videos/.*differs from its manif"):
        write_release([part], tmp_path / "release", ReleaseInfo("p", 1, "c" * 64, "yam"))
    assert not (tmp_path / "release").exists()
