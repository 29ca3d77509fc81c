"""Processing against a real S3 API on loopback (moto server), with the faults the brief names:
the store stopped mid-upload, the store unreachable or misconfigured, the database away."""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
import time
import uuid
from typing import TYPE_CHECKING, Any

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

import flows.retry
from flows.process_episode import process_episode
from raiden_platform.conversion import pipeline
from raiden_platform.db import files, runs
from raiden_platform.db.engine import make_engine, session_scope
from raiden_platform.db.processing import claim_episode
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.storage import PutResult
from raiden_platform.storage.s3 import S3ObjectStore
from tests.fixtures.s3 import SECRET_ACCESS_KEY, MotoServer, ResettingStore
from tests.flows.conftest import Processing, process_each

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client


def _versions(s3_client: S3Client, bucket: str) -> dict[str, int]:
    counts: dict[str, int] = {}
    for page in s3_client.get_paginator("list_object_versions").paginate(Bucket=bucket):
        for version in page.get("Versions", []):
            counts[version["Key"]] = counts.get(version["Key"], 0) + 1
    return counts


def _stored_rows(processing: Processing, episode_id: uuid.UUID) -> list[tuple[str, str, int]]:
    with session_scope(processing.sessions) as session:
        return [(row.s3_key or "", row.sha256, row.bytes)
                for kind in (FileKind.RAW, FileKind.PROCESSED)
                for row in files.files_of(session, episode_id, kind)]  # fmt: skip


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)  # the store's part
def test_objects_in_the_bucket_carry_the_recorded_checksums(
    processing: Processing, s3_endpoint: str, bucket: str, s3_client: S3Client
) -> None:
    processing.use_s3(s3_endpoint, bucket)
    process_each(processing)
    versions = _versions(s3_client, bucket)
    for episode_id in processing.episodes:
        row = processing.episode(episode_id)
        assert row.s3_uri == f"s3://{bucket}/raiden/sim-test/pick_cube/{episode_id}"
        stored = _stored_rows(processing, episode_id)
        for key, sha256, size in stored:
            head = s3_client.head_object(Bucket=bucket, Key=key, ChecksumMode="ENABLED")
            assert head["ContentLength"] == size
            assert head["Metadata"]["sha256"] == sha256
        prefix = f"raiden/sim-test/pick_cube/{episode_id}/"
        keys = {k for k in versions if k.startswith(prefix)}
        # Every recorded file, plus the two manifests (the commit markers of each tree).
        assert keys == {k for k, _, _ in stored} | {
            prefix + "raw/manifest.json",
            prefix + "processed/manifest.json",
        }


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)  # the store's part
def test_a_store_stopped_mid_upload_resumes_without_sending_objects_again(
    processing: Processing, s3_endpoint: str, bucket: str, s3_client: S3Client,
    s3_server: MotoServer, monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    s3_client.put_bucket_versioning(Bucket=bucket,
                                    VersioningConfiguration={"Status": "Enabled"})  # fmt: skip
    processing.use_s3(s3_endpoint, bucket)
    processing.set(RAIDEN_S3_MAX_ATTEMPTS="1", RAIDEN_UPLOAD_RETRIES="3")
    sent: list[str] = []
    real_put = S3ObjectStore.put_file

    def put_then_stop(self: S3ObjectStore, *args: Any, **kwargs: Any) -> PutResult:
        result = real_put(self, *args, **kwargs)
        if not result.skipped:
            sent.append(result.key)
            if len(sent) == 10:
                s3_server.stop()  # the store goes away in the middle of the upload
        return result

    real_condition = flows.retry.retry_on_storage_error
    retried: list[str] = []

    def back_before_retry(task: Any, task_run: Any, state: Any) -> bool:
        retried.append(task_run.name)
        s3_server.start()
        return real_condition(task, task_run, state)

    monkeypatch.setattr(S3ObjectStore, "put_file", put_then_stop)
    monkeypatch.setattr(flows.retry, "retry_on_storage_error", back_before_retry)
    episode_id = processing.episodes[0]
    result = process_episode(str(episode_id))
    assert result["outcome"] == "uploaded"
    assert len(retried) == 1 and retried[0].startswith("upload-")
    versions = _versions(s3_client, bucket)
    assert versions and set(versions.values()) == {1}, "an object was uploaded twice"
    assert len(sent) == len(set(sent)) == len(versions)
    with session_scope(processing.sessions) as session:
        upload = runs.runs_of(session, episode_id)[-1]
    assert upload.stage == "upload" and upload.outcome == "completed"
    assert upload.parameters["skipped"] == 10  # what the first attempt stored was kept
    assert upload.parameters["sent"] == len(versions) - 10


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the store's part
def test_an_unreachable_store_leaves_the_episode_validated_for_a_later_sweep(
    processing: Processing, s3_endpoint: str, bucket: str, caplog: pytest.LogCaptureFixture
) -> None:
    processing.use_s3("http://127.0.0.1:9", bucket)  # nothing listens on the discard port
    processing.set(RAIDEN_S3_MAX_ATTEMPTS="1", RAIDEN_UPLOAD_RETRIES="1")
    episode_id = processing.episodes[0]
    with caplog.at_level(logging.INFO):
        state = process_episode(str(episode_id), return_state=True)
    assert state.is_failed()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.VALIDATED
    assert row.claimed_by is None
    assert row.processing_error is not None
    assert "upload failed, will retry" in row.processing_error
    assert "Could not connect" in row.processing_error
    assert SECRET_ACCESS_KEY not in row.processing_error + caplog.text
    with session_scope(processing.sessions) as session:
        upload = runs.runs_of(session, episode_id)[-1]
    assert (upload.stage, upload.outcome) == ("upload", "failed")

    processing.use_s3(s3_endpoint, bucket)  # the store is back: the next run takes it again
    assert process_episode(str(episode_id))["outcome"] == "uploaded"
    with session_scope(processing.sessions) as session:
        stages = [(r.stage, r.outcome) for r in runs.runs_of(session, episode_id)]
    assert stages[4:] == [("convert", "skipped"), ("align", "skipped"),
                          ("validate", "completed"), ("upload", "completed")]  # fmt: skip


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the store's part
def test_a_missing_bucket_is_one_clear_line(processing: Processing, s3_endpoint: str) -> None:
    processing.use_s3(s3_endpoint, "raiden-no-such-bucket")
    processing.set(RAIDEN_UPLOAD_RETRIES="0")
    episode_id = processing.episodes[0]
    assert process_episode(str(episode_id), return_state=True).is_failed()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.VALIDATED
    assert row.processing_error is not None and "NoSuchBucket" in row.processing_error
    assert "\n" not in row.processing_error


def test_transient_database_errors_are_retried(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []
    real_finish = runs.finish_run

    def flaky_finish(*args: Any, **kwargs: Any) -> None:
        calls.append(1)
        if len(calls) in (2, 3):  # the second stage end, twice: the database went away
            raise OperationalError(
                "UPDATE processing_runs ...",
                {},
                Exception("server closed the connection unexpectedly"),
            )
        real_finish(*args, **kwargs)

    monkeypatch.setattr(runs, "finish_run", flaky_finish)
    episode_id = processing.episodes[0]
    assert process_episode(str(episode_id))["outcome"] == "uploaded"
    assert len(calls) == 6  # four stages, two of them retried
    with session_scope(processing.sessions) as session:
        assert [r.outcome for r in runs.runs_of(session, episode_id)] == ["completed"] * 4


def test_a_database_that_stays_away_leaves_the_claim_to_expire(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    processing.set(RAIDEN_DB_RETRIES="1", RAIDEN_CLAIM_TTL_S="3")
    real_record = files.record_uploads

    def down(*args: Any, **kwargs: Any) -> int:
        raise OperationalError("UPDATE episode_files ...", {}, Exception("connection refused"))

    monkeypatch.setattr(files, "record_uploads", down)
    episode_id = processing.episodes[0]
    assert process_episode(str(episode_id), return_state=True).is_failed()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.VALIDATED and row.claimed_by is not None
    monkeypatch.setattr(files, "record_uploads", real_record)
    with session_scope(processing.sessions) as session:  # the claim is still fresh
        taken = claim_episode(session, episode_id, "w2", stale_after_s=3,
                              converter_version=pipeline.CONVERTER_VERSION)  # fmt: skip
    assert taken.work is None and "is processing it" in taken.reason
    time.sleep(3.2)  # the claim expires
    assert process_episode(str(episode_id))["outcome"] == "uploaded"
    with session_scope(processing.sessions) as session:
        outcomes = [(r.stage, r.outcome) for r in runs.runs_of(session, episode_id)]
    # Taken over after the claim expired; everything was already stored, so nothing is sent.
    assert ("upload", "abandoned") in outcomes and outcomes[-1] == ("upload", "skipped")


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_postgres_connections_killed_mid_flow(processing: Processing) -> None:
    """The server drops every connection of the database three times while the flow runs."""
    admin = make_engine(processing.db_url.rsplit("/", 1)[0] + "/postgres",
                        isolation_level="AUTOCOMMIT")  # fmt: skip
    database = processing.db_url.rsplit("/", 1)[1]
    killed: list[int] = []
    stop = threading.Event()

    def kill() -> None:
        while len(killed) < 3 and not stop.wait(0.25):
            with admin.connect() as conn:
                found = conn.execute(
                    text(
                        "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                        "WHERE datname = :db AND pid <> pg_backend_pid()"
                    ),
                    {"db": database},
                )
                killed.append(int(found.scalar_one()))

    killer = threading.Thread(target=kill)
    killer.start()
    try:
        result = process_episode(str(processing.episodes[0]))
    finally:
        stop.set()
        killer.join()
        admin.dispose()
    assert result["outcome"] == "uploaded"
    assert sum(killed) >= 1


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the files' part
def test_a_file_changed_on_disk_fails_the_episode(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    from raiden_platform.errors import ChecksumMismatchError
    from raiden_platform.storage import LocalObjectStore

    def changed(self: LocalObjectStore, local_path: Any, key: str, **kwargs: Any) -> PutResult:
        raise ChecksumMismatchError(f"{local_path} has sha256 0, not 1", key=key, expected="1",
                                    actual="0", found_in="local file")  # fmt: skip

    monkeypatch.setattr(LocalObjectStore, "put_file", changed)
    episode_id = processing.episodes[0]
    assert process_episode(str(episode_id), return_state=True).is_failed()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.FAILED and row.claimed_by is None
    assert row.processing_error is not None and "changed on disk" in row.processing_error
    with session_scope(processing.sessions) as session:
        assert runs.runs_of(session, episode_id)[-1].outcome == "failed"


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # console output, not the DB
def test_process_against_a_store_that_resets_connections_is_quiet(
    processing: Processing, resetting_store: ResettingStore, prefect_api: str
) -> None:
    """A fault the flows handle (the upload retried, then left for a later sweep) is one line
    per episode on the console: no traceback, no repeated URLs; the run logs keep them."""
    processing.use_s3(resetting_store.endpoint, "raiden-lab")
    processing.set(RAIDEN_S3_MAX_ATTEMPTS="2", RAIDEN_UPLOAD_RETRIES="1")
    env = {**processing.subprocess_env(prefect_api), "COLUMNS": "120"}
    done = subprocess.run(
        [sys.executable, "-m", "raiden_platform.cli", "process", "pick_cube/0", "pick_cube/1"],
        env=env, cwd=processing.data_dir, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    output = done.stdout + done.stderr
    assert done.returncode == 1, output
    assert "Traceback" not in output and resetting_store.resets > 0, output
    lines = [line for line in output.splitlines() if line.strip()]
    # The first line, two progress bars, the table (5 + 2 rows), a line per episode, the sum.
    assert len(lines) <= 14, output
    for label in ("pick_cube/0000", "pick_cube/0001"):
        (said,) = [line for line in lines if line.startswith(f"{label}: ")]
        assert "upload failed, will retry on a later sweep" in said, said
        assert len(said) <= 240
    assert "0 of 2 episodes uploaded" in output
    for episode_id in processing.episodes[:2]:
        assert processing.episode(episode_id).processing_state is ProcessingState.VALIDATED
