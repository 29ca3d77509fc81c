"""`process-episode` and `sweep` end to end on fixture episodes from the simulated rig, with the
local object store: the success path, bad input, re-runs and a converter version bump."""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import pytest
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

from flows import conversion_tasks
from flows.context import worker_host
from flows.conversion_tasks import gpu_limit_name
from flows.process_episode import process_episode
from flows.states import state_result
from flows.sweep import reprocess, sweep
from raiden_platform.conversion import layout, pipeline
from raiden_platform.conversion.validation import CHECK_NAMES
from raiden_platform.db import files, runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, ProcessingRun
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.storage import LocalObjectStore, sha256_file
from raiden_platform.storage.configured import LOCAL_STORE_DIR
from tests.fixtures.pyzed_fake import FAKES, add_zed_recording
from tests.flows.conftest import Processing, latest_artifact, process_each, task_runs_of


def _runs(processing: Processing, episode_id: uuid.UUID) -> list[ProcessingRun]:
    with session_scope(processing.sessions) as session:
        found = runs.runs_of(session, episode_id)
        session.expunge_all()
        return found


def _assert_stored(processing: Processing, episode_id: uuid.UUID) -> int:
    """Every raw and processed file has a key, and the object under it has its checksum."""
    store = LocalObjectStore(processing.data_dir / LOCAL_STORE_DIR)
    checked = 0
    with session_scope(processing.sessions) as session:
        for kind in (FileKind.RAW, FileKind.PROCESSED):
            rows = files.files_of(session, episode_id, kind)
            assert rows, f"no {kind} files recorded"
            for row in rows:
                assert row.s3_key is not None and row.uploaded_at is not None, row.relative_path
                assert f"/{episode_id}/{kind.value}/{row.relative_path}" in row.s3_key
                info = store.head(row.s3_key)
                assert info is not None and info.size_bytes == row.bytes
                assert sha256_file(store.root / row.s3_key) == row.sha256
                checked += 1
    return checked


def test_sweep_processes_every_ready_episode(processing: Processing) -> None:
    counts = sweep()
    errors = {str(e): processing.episode(e).processing_error for e in processing.episodes}
    assert counts == {"uploaded": 3}, errors
    for episode_id in processing.episodes:
        row = processing.episode(episode_id)
        assert row.processing_state is ProcessingState.UPLOADED, row.processing_error
        assert row.converter_version == pipeline.CONVERTER_VERSION
        assert row.claimed_by is None and row.processing_error is None
        assert row.s3_uri is not None and row.s3_uri.endswith(f"/pick_cube/{episode_id}")
        assert row.processed_path == f"processed/pick_cube/{row.episode_index:04d}"
        assert row.processed_frame_count and row.processed_frame_count > 20
        stages = _runs(processing, episode_id)
        assert [(r.stage, r.outcome) for r in stages] == [
            ("convert", "completed"), ("align", "completed"),
            ("validate", "completed"), ("upload", "completed"),
        ]  # fmt: skip
        assert len({r.flow_run_id for r in stages}) == 1 and stages[0].flow_run_id
        with session_scope(processing.sessions) as session:
            checks = runs.checks_of_run(session, stages[2].id)
            assert sorted(c.name for c in checks) == sorted(CHECK_NAMES)
        assert _assert_stored(processing, episode_id) > 20


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # Prefect's part
def test_flow_runs_and_artifacts_name_the_episode(processing: Processing) -> None:
    episode_id = processing.episodes[1]
    process_episode(str(episode_id))
    row = processing.episode(episode_id)
    flow_run_id = _runs(processing, episode_id)[0].flow_run_id
    assert flow_run_id is not None
    with get_client(sync_client=True) as client:
        (flow_run,) = client.read_flow_runs(
            flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[uuid.UUID(flow_run_id)]))
        )
        assert flow_run.name == f"pick_cube-{row.episode_index:04d}-{str(episode_id)[:8]}"
    label = f"pick_cube/{row.episode_index:04d}"
    expected = {f"convert-{c}-{label}" for c in ("scene", "left_wrist")}
    expected |= {f"align-{label}", f"validate-{label}", f"upload-{label}"}
    assert expected <= set(task_runs_of(flow_run.id, expected))
    summary = latest_artifact(f"episode-{episode_id}")
    assert summary is not None and summary.data is not None
    assert "uploaded" in str(summary.data) and label in str(summary.data)
    table = latest_artifact(f"checks-{episode_id}")
    assert table is not None
    assert {r["check"] for r in json.loads(str(table.data))} == set(CHECK_NAMES)
    location = latest_artifact(f"location-{episode_id}")
    assert location is not None and row.s3_uri is not None and row.s3_uri in str(location.data)


def test_a_rerun_is_a_no_op(processing: Processing) -> None:
    process_each(processing)
    before = {e: (processing.episode(e).updated_at, len(_runs(processing, e)))
              for e in processing.episodes}  # fmt: skip
    store = processing.data_dir / LOCAL_STORE_DIR
    objects = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    assert sweep() == {}
    result = process_episode(str(processing.episodes[0]))
    assert result["outcome"] == "skipped" and "already uploaded" in result["reason"]
    after = {e: (processing.episode(e).updated_at, len(_runs(processing, e)))
             for e in processing.episodes}  # fmt: skip
    assert after == before
    assert {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()} == objects


# Reconverting is the same flow code on either database (their claim queries are tested on both
# in tests/db); one backend keeps these two slow tests (~10 s each) in the suite's time budget.
@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_a_converter_version_bump_reprocesses(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    process_each(processing)
    first_key = json.loads(
        (processing.data_dir / "processed/pick_cube/0000" / layout.METADATA_FILE).read_text()
    )["conversion_key"]
    monkeypatch.setattr(pipeline, "CONVERTER_VERSION", "1.0+test-bump")
    assert sweep() == {"uploaded": 3}
    for episode_id in processing.episodes:
        row = processing.episode(episode_id)
        assert row.converter_version == "1.0+test-bump"
        stages = _runs(processing, episode_id)
        assert [r.stage for r in stages].count("convert") == 2
        assert stages[-1].converter_version == "1.0+test-bump"
        assert all(r.outcome == "completed" for r in stages)
    metadata = json.loads(
        (processing.data_dir / "processed/pick_cube/0000" / layout.METADATA_FILE).read_text()
    )
    assert metadata["conversion_key"] != first_key
    assert sweep() == {}


def _corrupt(path: Path) -> None:
    """Same size (so the manifest's size check passes), garbage content."""
    path.write_bytes(bytes(range(256)) * (path.stat().st_size // 256) + b"\0" *
                     (path.stat().st_size % 256))  # fmt: skip


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the converter's part
def test_corrupt_input_fails_that_episode_only(processing: Processing) -> None:
    bad = processing.episodes[1]
    bad_row = processing.episode(bad)
    camera_file = processing.data_dir / bad_row.raw_path / "cameras" / "left_wrist.db3"
    _corrupt(camera_file)
    counts = sweep()
    assert counts == {"uploaded": 2, "failed": 1}
    row = processing.episode(bad)
    assert row.processing_state is ProcessingState.FAILED
    assert row.processing_error is not None and "left_wrist.db3" in row.processing_error
    assert row.claimed_by is None
    stages = _runs(processing, bad)
    assert [(r.stage, r.outcome) for r in stages] == [("convert", "failed")]  # not retried
    assert stages[0].error == row.processing_error
    assert not list((processing.data_dir / "processed" / "pick_cube").glob(".staging-*"))
    for good in set(processing.episodes) - {bad}:
        assert processing.episode(good).processing_state is ProcessingState.UPLOADED
    assert sweep() == {}  # a failed episode is not retried by the sweep
    summary = latest_artifact(f"episode-{bad}")
    assert summary is not None and "failed" in str(summary.data)


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # the converter's part
def test_a_missing_file_fails_with_its_name(processing: Processing) -> None:
    episode_id = processing.episodes[0]
    (processing.data_dir / processing.episode(episode_id).raw_path / "robot_data.npz").unlink()
    state = process_episode(str(episode_id), return_state=True)
    assert state.is_failed()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.FAILED
    assert row.processing_error is not None and "robot_data.npz" in row.processing_error


# One backend, as for the version bump above.
@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_reprocess_converts_again_what_is_done_or_failed(processing: Processing) -> None:
    process_each(processing)
    with session_scope(processing.sessions) as session:
        session.get_one(Episode, processing.episodes[2]).processing_state = ProcessingState.FAILED
    assert reprocess(task="pick_cube") == {"uploaded": 3}
    for episode_id in processing.episodes:
        stages = _runs(processing, episode_id)
        assert [r.stage for r in stages].count("convert") == 2
        assert stages[4].parameters["reconvert"] is True
    assert reprocess(task="no_such_task") == {}


def test_an_episode_that_is_not_ready_is_left_alone(processing: Processing) -> None:
    episode_id = processing.episodes[0]
    with session_scope(processing.sessions) as session:
        session.get_one(Episode, episode_id).verdict = "failure"  # type: ignore[assignment]
    result = process_episode(str(episode_id))
    assert result["outcome"] == "skipped" and "verdict is failure" in result["reason"]
    assert _runs(processing, episode_id) == []
    assert processing.episode(episode_id).processing_state is ProcessingState.NONE
    # In the UI: Completed, named Skipped, with the reason; the run's name says so too.
    state = process_episode(str(episode_id), return_state=True)
    assert state.is_completed() and state.name == "Skipped"
    assert state.message == "left as it is: its verdict is failure, not success"
    assert state_result(state)["outcome"] == "skipped"  # see test_reprocess_since.py
    with get_client(sync_client=True) as client:
        run = client.read_flow_run(state.state_details.flow_run_id)  # type: ignore[arg-type]
    assert run.name == f"skipped-pick_cube-0000-{str(episode_id)[:8]}"
    assert run.state is not None and run.state.name == "Skipped"


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)  # the converter's part
def test_a_zed_camera_converts_in_its_own_process_under_the_gpu_limit(
    processing: Processing, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A ZED recording added to an episode, decoded by the FAKE pyzed.sl (no ZED SDK here) in
    a child process, while the worker's GPU limit is held; its task is tagged zed-gpu."""
    episode_id = processing.episodes[0]
    add_zed_recording(processing.data_dir / processing.episode(episode_id).raw_path)
    search_path = os.pathsep.join([str(FAKES), os.environ.get("PYTHONPATH", "")])
    monkeypatch.setenv("PYTHONPATH", search_path)  # the child finds the fake SDK
    children: list[str] = []
    real_extract = pipeline.extract_in_subprocess

    def spy(job: pipeline.ConversionJob, camera: str, progress: object = None) -> object:
        children.append(camera)
        return real_extract(job, camera, progress)  # type: ignore[arg-type]

    monkeypatch.setattr(conversion_tasks, "extract_in_subprocess", spy)
    assert process_episode(str(episode_id))["outcome"] == "uploaded"
    assert children == ["top"]
    with session_scope(processing.sessions) as session:
        paths = {f.relative_path for f in files.files_of(session, episode_id, FileKind.PROCESSED)}
        raw = {f.relative_path for f in files.files_of(session, episode_id, FileKind.RAW)}
    assert "rgb/top/000000.png" in paths and "depth/top/000000.png" in paths
    assert "cameras/top.svo2" in raw  # the raw rows follow the manifest that was uploaded
    limit_name = gpu_limit_name(worker_host())
    with get_client(sync_client=True) as client:
        limit = client.read_global_concurrency_limit_by_name(limit_name)
        run_id = uuid.UUID(_runs(processing, episode_id)[0].flow_run_id or "")
    expected = {"convert-top-pick_cube/0000", "convert-scene-pick_cube/0000"}
    tagged = {name: t.tags for name, t in task_runs_of(run_id, expected).items()}
    assert limit.limit == 1
    assert "zed-gpu" in tagged["convert-top-pick_cube/0000"]
    assert "zed-gpu" not in tagged["convert-scene-pick_cube/0000"]
