"""A worker whose data dir lacks the raw episode (the rig's disk is elsewhere) fetches it from
the bucket into a scratch dir by the keys the rig's after-commit upload recorded, checks every
file against the raw manifest, and removes the copy; a stored file that differs fails the
episode with the reason, one not uploaded yet is given back. The whole lab with separate data
dirs is tests/flows/test_work_pool.py."""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from flows.process_episode import process_episode
from flows.raw_fetch import SCRATCH_DIR
from raiden_platform.db import runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState
from raiden_platform.recording.after_commit import CommittedEpisode, RawUploader
from raiden_platform.storage.s3 import S3ObjectStore
from tests.flows.conftest import Processing

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client

pytestmark = pytest.mark.parametrize("backend", ["postgresql"], indirect=True)


def _upload_then_move_away(processing: Processing, store: S3ObjectStore, rig_dir: Path,
                           episodes: list[uuid.UUID]) -> None:  # fmt: skip
    """What the rig does (upload after commit), then the rig's disk goes out of reach."""
    uploader = RawUploader(store, "raiden", processing.sessions)
    for episode_id in episodes:
        row = processing.episode(episode_id)
        uploader.submit(CommittedEpisode(episode_id, "pick_cube", row.episode_index, "sim-test",
                                         processing.data_dir / row.raw_path))  # fmt: skip
    assert uploader.close(60) and sorted(uploader.uploaded) == sorted(episodes)
    for episode_id in episodes:
        raw = processing.data_dir / processing.episode(episode_id).raw_path
        shutil.move(raw, rig_dir / raw.name)


def test_a_worker_without_the_raw_episode_fetches_and_checks_it(
    processing: Processing, s3_endpoint: str, bucket: str, s3_client: S3Client, tmp_path: Path
) -> None:
    processing.use_s3(s3_endpoint, bucket)
    store = S3ObjectStore(s3_client, bucket)
    good, damaged = processing.episodes[:2]
    (tmp_path / "rig").mkdir()
    _upload_then_move_away(processing, store, tmp_path / "rig", [good, damaged])

    assert process_episode(str(good))["outcome"] == "uploaded"
    with session_scope(processing.sessions) as session:
        convert = runs.runs_of(session, good)[0]
        assert convert.stage == "convert" and convert.parameters["raw"] == "fetched"
        assert convert.parameters["raw_manifest"] == store.uri(
            f"raiden/sim-test/pick_cube/{good}/raw/manifest.json"
        )
        assert convert.parameters["raw_files"] >= 4  # metadata, robot data, two cameras
    assert not (processing.data_dir / processing.episode(good).raw_path).exists()
    assert (processing.data_dir / "processed" / "pick_cube").is_dir()
    assert not any((processing.data_dir / SCRATCH_DIR).iterdir())  # the copy is gone

    key = f"raiden/sim-test/pick_cube/{damaged}/raw/robot_data.npz"
    s3_client.put_object(Bucket=bucket, Key=key, Body=b"not the recorded robot data")
    state = process_episode(str(damaged), return_state=True)
    assert state.is_failed()
    row = processing.episode(damaged)
    assert row.processing_state is ProcessingState.FAILED and row.claimed_by is None
    assert key in (row.processing_error or "") and "the stored raw episode" in (
        row.processing_error or ""
    ), row.processing_error
    assert not any((processing.data_dir / SCRATCH_DIR).iterdir())


def test_an_episode_not_in_the_store_yet_is_given_back(
    processing: Processing, s3_endpoint: str, bucket: str, tmp_path: Path
) -> None:
    processing.use_s3(s3_endpoint, bucket)
    target = processing.episodes[0]
    raw = processing.data_dir / processing.episode(target).raw_path
    shutil.move(raw, tmp_path / raw.name)  # on the rig, not uploaded
    state = process_episode(str(target), return_state=True)
    assert state.is_failed()
    row = processing.episode(target)
    assert row.claimed_by is None and row.processing_state is ProcessingState.QUEUED
    assert "fetching the raw episode failed, will retry on a later sweep" in (
        row.processing_error or ""
    ) and "neither in" in (row.processing_error or ""), row.processing_error
