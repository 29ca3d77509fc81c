"""`build-dataset` and `raiden dataset` end to end on fixture episodes converted and recorded
as the processing flow leaves them (`convert_as_uploaded`: without a processing flow run
each, and without its validation failing a test that is not about it): publish, no-op
rebuild, append re-encoding only the new episode, verification of the stored copy, bad input
leaving nothing visible, and a crashed build resumed."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from sqlalchemy import select

from flows import build_dataset as build_module
from flows import dataset_store
from flows.build_dataset import build_dataset
from raiden_platform.datasets import lerobot_episode
from raiden_platform.datasets.options import parse_options
from raiden_platform.datasets.parts import manifest_sha256
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.verify import verify_dataset
from raiden_platform.db import releases
from raiden_platform.db.datasets import get_dataset
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import DatasetReleaseEpisode
from raiden_platform.errors import DatasetError, StorageError, UserError
from raiden_platform.storage import LocalObjectStore
from raiden_platform.storage.configured import LOCAL_STORE_DIR
from tests.datasets.db_rows import convert_as_uploaded
from tests.fixtures.cli import run
from tests.flows.conftest import Processing, latest_artifact

pytestmark = pytest.mark.slow


def _store(processing: Processing) -> LocalObjectStore:
    return LocalObjectStore(processing.data_dir / LOCAL_STORE_DIR)


def _release(processing: Processing, name: str, version: int) -> releases.DatasetRelease:
    with session_scope(processing.sessions) as session:
        release = releases.get_release(session, name, version)
        session.expunge(release)
        return release


# One backend: the SQL is tested on both in tests/datasets; these runs cost ~10-30 s each.
@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_publish_rebuild_append_and_verify(processing: Processing) -> None:
    first_two, last = processing.episodes[:2], processing.episodes[2]
    convert_as_uploaded(processing.sessions, processing.data_dir, first_two)
    created = run("dataset", "create", "picks", "--task", "pick_cube", "--vcodec", "h264",
                  "--crf", "23")  # fmt: skip
    assert created.exit_code == 0 and "2 uploaded episode(s) match now" in created.stdout
    result = build_dataset("picks")
    assert result["outcome"] == "published" and result["encoded"] == 2, result
    v1 = _release(processing, "picks", 1)
    assert v1.state == "published" and v1.episode_count == 2 and v1.frame_count > 40
    store = _store(processing)
    prefix = dataset_store.release_prefix("raiden", "picks", 1)
    assert store.exists(f"{prefix}/manifest.json") and v1.uri == store.uri(prefix)
    stored = dataset_store.fetch(store, prefix, processing.data_dir / "fetched")
    assert verify_dataset(stored).passed
    verdict = latest_artifact("dataset-verify-picks-v1")
    assert verdict is not None and all(row["passed"] for row in json.loads(str(verdict.data)))
    table = latest_artifact("dataset-picks-v1")
    assert table is not None and len(json.loads(str(table.data))) == 2
    # Unchanged: nothing to do, in well under 2 s, before Prefect is even started.
    started = time.perf_counter()
    again = run("dataset", "build", "picks")
    assert again.exit_code == 0 and "picks@1 is up to date" in again.stdout, again.output
    assert time.perf_counter() - started < 2.0
    # A new uploaded episode: version 2, and only that episode is encoded. The parts made
    # here are gone (as for a build on another machine): the build fetches them from the store.
    parts = processing.data_dir / "datasets" / "parts"
    shutil.rmtree(parts)
    convert_as_uploaded(processing.sessions, processing.data_dir, [last])
    grown = run("dataset", "build", "picks")  # the flow, run by the command
    assert grown.exit_code == 0, grown.output
    assert "picks@2 published" in grown.stdout and "1 of 3 episodes encoded" in grown.stdout
    assert len([p for p in parts.iterdir() if (p / "manifest.json").is_file()]) == 3
    diff = run("dataset", "diff", "picks@1", "picks@2")
    assert diff.exit_code == 0 and "added" in diff.stdout and "pick_cube/0002" in diff.stdout
    shown = run("dataset", "show", "picks@2")
    assert shown.exit_code == 0 and "published" in shown.stdout and "pick_cube/0000" in shown.stdout
    listed = run("dataset", "list")
    assert listed.exit_code == 0 and "picks" in listed.stdout
    # Verified incrementally: v1's two episodes passed before, the new one's frames were
    # checked against its PNGs by its own export; the release's frames counted by packet.
    verdict = latest_artifact("dataset-verify-picks-v2")
    assert verdict is not None
    details = {row["check"]: row["detail"] for row in json.loads(str(verdict.data))}
    assert "counted by packet" in details["video_frames"], details
    # What the verdicts spared is a note (in the table's description), not a check.
    assert "export_media" not in details, details
    note = str(verdict.description)
    assert "1 of 3 episodes' frames checked" in note, note
    assert "2 passed before" in note and "0 compared here" in note, note
    assert "checked by its export" in details["rgb_psnr"], details
    checked = run("dataset", "verify", str(_release(processing, "picks", 2).uri))
    assert checked.exit_code == 0, checked.output
    assert "depth_round_trip" in checked.stdout and "passes" in checked.stdout
    assert "packet" in checked.stdout
    full = run("dataset", "verify", "--full", str(_release(processing, "picks", 2).uri))
    assert full.exit_code == 0 and "packet" not in full.stdout, full.output
    # WebDataset from the same selection, built here without Prefect.
    shards = run("dataset", "build", "picks", "--format", "webdataset", "--local",
                 str(processing.data_dir / "out"))  # fmt: skip
    assert shards.exit_code == 0, shards.output
    assert list((processing.data_dir / "out/picks/v3").glob("shard-*.tar"))


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_bad_input_and_a_crash_leave_nothing_visible(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    convert_as_uploaded(processing.sessions, processing.data_dir, processing.episodes[:2])
    assert (
        run("dataset", "create", "none", "--task", "pick_cube", "--rig", "elsewhere").exit_code == 0
    )
    nothing = run("dataset", "build", "none")
    assert nothing.exit_code == 2
    assert "no uploaded episode matches its selection" in nothing.stderr
    with pytest.raises(UserError):
        build_dataset("none")
    assert (
        run("dataset", "create", "picks", "--task", "pick_cube", "--vcodec", "h264").exit_code == 0
    )
    # The store refuses the release upload once: the build fails, the release is failed and
    # unpublished, and nothing of it is listed in the store.
    real_upload = dataset_store.upload

    def flaky(store: LocalObjectStore, root: Path, key_prefix: str) -> object:
        if "/_parts/" not in key_prefix:
            raise StorageError("the store is away", key=key_prefix)
        return real_upload(store, root, key_prefix)

    monkeypatch.setattr(build_module.keys, "upload", flaky)
    with pytest.raises(StorageError):
        build_dataset("picks")
    failed = _release(processing, "picks", 1)
    assert failed.state == "failed" and "store is away" in (failed.error or "")
    prefix = dataset_store.release_prefix("raiden", "picks", 1)
    assert not _store(processing).exists(f"{prefix}/manifest.json")
    monkeypatch.setattr(build_module.keys, "upload", real_upload)
    resumed = build_dataset("picks")  # same content: the same version, parts reused
    assert (resumed["release"], resumed["encoded"]) == ("picks@1", 0), resumed
    assert _release(processing, "picks", 1).state == "published"
    shards = build_dataset("picks", fmt="webdataset")  # another format: another release
    assert (shards["outcome"], shards["release"]) == ("published", "picks@2"), shards
    stored = dataset_store.release_prefix("raiden", "picks", 2)
    assert _store(processing).exists(f"{stored}/manifest.jsonl")
    assert _release(processing, "picks", 2).frame_count == shards["frames"] > 0
    # An episode whose export fails its verification (depth codes off in the encoder): the
    # release fails naming the check, in one line from the command; no part of it is kept.
    parts_before = sorted(i.key for i in _store(processing).list("raiden/datasets/_parts/"))
    real_codes = lerobot_episode.depth_codes
    monkeypatch.setattr(lerobot_episode, "depth_codes", lambda mm, top: real_codes(mm, top) + 2)
    assert run("dataset", "create", "off", "--task", "pick_cube", "--vcodec", "h264",
               "--crf", "21").exit_code == 0  # fmt: skip
    with pytest.raises(DatasetError, match="failed verification: depth_round_trip"):
        build_dataset("off")
    off = _release(processing, "off", 1)
    assert off.state == "failed" and "depth_round_trip" in (off.error or ""), off.error
    assert not _store(processing).exists(
        f"{dataset_store.release_prefix('raiden', 'off', 1)}/manifest.json"
    )
    assert sorted(i.key for i in _store(processing).list("raiden/datasets/_parts/")) == parts_before
    local = run("dataset", "build", "off", "--local", str(processing.data_dir / "out"))
    errors = [line for line in local.stderr.splitlines() if line.startswith("error:")]
    assert local.exit_code != 0 and len(errors) == 1 and "depth_round_trip" in errors[0], local
    assert not (processing.data_dir / "out/off/v1").exists()
    monkeypatch.setattr(lerobot_episode, "depth_codes", real_codes)
    # A processed file that no longer matches its manifest: a one-line error, no release.
    episode = processing.episode(processing.episodes[0])
    assert episode.processed_path is not None
    png = processing.data_dir / episode.processed_path / "rgb/scene/000001.png"
    png.write_bytes(png.read_bytes()[:-1] + b"x")
    assert run("dataset", "create", "other", "--task", "pick_cube", "--crf", "20").exit_code == 0
    broken = run("dataset", "build", "other", "--local", str(processing.data_dir / "out"))
    assert broken.exit_code == 2 and "fails its manifest" in broken.stderr, broken.output
    errors = [line for line in broken.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in broken.stderr
    assert not (processing.data_dir / "out/other/v1").exists()
    with session_scope(processing.sessions) as session:
        assert releases.get_release(session, "other", 1).state == "failed"
    with pytest.raises(DatasetError, match="fails its manifest"):
        build_dataset("other")


def _part_manifests(processing: Processing, name: str) -> list[str | None]:
    with session_scope(processing.sessions) as session:
        release = releases.get_release(session, name, 1)
        rows = session.scalars(
            select(DatasetReleaseEpisode)
            .where(DatasetReleaseEpisode.release_id == release.id)
            .order_by(DatasetReleaseEpisode.position)
        )
        return [r.part_manifest_sha256 for r in rows]


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_part_re_exported_under_a_published_key_is_decoded(processing: Processing) -> None:
    """Issue #15: a published release vouches for the part it was written from, not for the
    export key: a part re-exported under that key (here without its own verification) is
    decoded and compared by the next build, while the unchanged one passed before."""
    convert_as_uploaded(processing.sessions, processing.data_dir, processing.episodes[:2])
    out = str(processing.data_dir / "out")
    for name in ("picks", "again"):  # the same selection: the same export keys
        created = run("dataset", "create", name, "--task", "pick_cube", "--vcodec", "h264")
        assert created.exit_code == 0, created.output
    first = run("dataset", "build", "picks", "--local", out)
    assert first.exit_code == 0 and "0 compared here, 0 passed before" in first.stdout, first
    parts = processing.data_dir / "datasets" / "parts"
    with session_scope(processing.sessions) as session:
        held = releases.release_episodes(session, releases.get_release(session, "picks", 1).id)
        options = parse_options(dict(get_dataset(session, "picks").export_options))
    recorded = _part_manifests(processing, "picks")
    assert recorded == [manifest_sha256(parts / e.export_key) for e in held]
    # Position 0's part made again under its key, unverified: its bytes and manifest are new
    # and consistent (the release's writer checks the part against its manifest).
    swapped = parts / held[0].export_key
    shutil.rmtree(swapped)
    processed = processing.episode(held[0].episode_id).processed_path
    assert processed is not None
    part = lerobot_episode.export_episode(
        load_processed(processing.data_dir / processed),
        swapped,
        options,
        held[0].export_key,
        verify=False,
    )
    assert "verification" not in part.meta and manifest_sha256(swapped) != recorded[0]
    second = run("dataset", "build", "again", "--local", out)
    assert second.exit_code == 0, second.output
    assert "again@1: 0 of 2 episodes' frames checked" in second.stdout, second.stdout
    assert "1 compared here, 1 passed before" in second.stdout, second.stdout
    assert _part_manifests(processing, "again") == [manifest_sha256(swapped), recorded[1]]
