"""Several workers on one database and one Prefect API: each episode is processed exactly
once, and a worker killed mid-episode has its claim expire and taken over, leaving no
duplicate or partial outputs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from flows.limits import EPISODE_LIMIT
from flows.sweep import sweep
from raiden_platform.conversion import pipeline
from raiden_platform.db import files, runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.processing import claim_episode
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.storage import LocalObjectStore
from raiden_platform.storage.configured import LOCAL_STORE_DIR
from tests.flows.conftest import Processing

REPO = Path(__file__).resolve().parents[2]


def _free_dead_slots() -> None:
    """What the Prefect server's repossessor does once a dead holder's lease expires (within
    flows.limits.LEASE_S): the test harness's API runs no services, so the test frees the
    killed worker's episode slot itself."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.actions import GlobalConcurrencyLimitUpdate

    with get_client(sync_client=True) as client:
        client.update_global_concurrency_limit(
            EPISODE_LIMIT, GlobalConcurrencyLimitUpdate(active_slots=0)
        )


def _worker(processing: Processing, prefect_api: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.flows.worker_process", *args],
        cwd=REPO, env=processing.subprocess_env(prefect_api), text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip


def _result(worker: subprocess.Popen[str], timeout_s: float = 240) -> dict[str, int]:
    output, _ = worker.communicate(timeout=timeout_s)
    assert worker.returncode == 0, output[-3000:]
    line = next(line for line in output.splitlines() if line.startswith("RESULT "))
    result: dict[str, int] = json.loads(line.removeprefix("RESULT "))
    return result


def test_two_workers_process_each_episode_exactly_once(
    processing: Processing, prefect_api: str
) -> None:
    """A sweep on one worker and, on the other, a run per episode (as events start them): they
    race for the same claims. (Two sweeps would not: only one runs at a time.)"""
    processing.set(RAIDEN_EPISODE_CONCURRENCY="1")
    episodes = [str(e) for e in processing.episodes]
    workers = [_worker(processing, prefect_api, "sweep"),
               _worker(processing, prefect_api, "episode", *episodes)]  # fmt: skip
    counts = [_result(w) for w in workers]
    assert sum(c.get("uploaded", 0) for c in counts) == 3, counts
    assert set(counts[0]) <= {"uploaded"} and set(counts[1]) <= {"uploaded", "skipped"}, counts
    assert sum(counts[1].values()) == 3, counts  # each of its runs either did it or found it taken
    flow_runs = set()
    for episode_id in processing.episodes:
        assert processing.episode(episode_id).processing_state is ProcessingState.UPLOADED
        with session_scope(processing.sessions) as session:
            stages = runs.runs_of(session, episode_id)
            assert [r.stage for r in stages] == ["convert", "align", "validate", "upload"]
            flow_runs |= {r.flow_run_id for r in stages}
    assert len(flow_runs) == 3  # one process-episode run per episode, whichever worker ran it


def test_a_killed_worker_is_taken_over_once_its_claim_expires(
    processing: Processing, prefect_api: str
) -> None:
    processing.set(RAIDEN_CLAIM_TTL_S="3")
    episode_id = processing.episodes[0]
    worker = _worker(processing, prefect_api, "episode", str(episode_id), "--stall-align", "120")
    deadline = time.monotonic() + 120
    while True:  # until the worker is in the middle of the align stage
        assert worker.poll() is None, worker.communicate()[0][-3000:]
        assert time.monotonic() < deadline, "the worker never reached the align stage"
        with session_scope(processing.sessions) as session:
            stages = [(r.stage, r.outcome) for r in runs.runs_of(session, episode_id)]
        if ("align", "running") in stages:
            break
        time.sleep(0.2)
    os.kill(worker.pid, signal.SIGKILL)
    worker.communicate()
    _free_dead_slots()
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.CONVERTING and row.claimed_by is not None
    with session_scope(processing.sessions) as session:  # not before the claim expires
        early = claim_episode(session, episode_id, "w2", stale_after_s=3,
                              converter_version=pipeline.CONVERTER_VERSION)  # fmt: skip
        assert early.work is None and "is processing it" in early.reason
    time.sleep(3.5)
    assert sweep(limit=1) == {"uploaded": 1}  # the stale claim is the oldest ready episode
    with session_scope(processing.sessions) as session:
        stages = [(r.stage, r.outcome) for r in runs.runs_of(session, episode_id)]
        keys = {row.s3_key for kind in (FileKind.RAW, FileKind.PROCESSED)
                for row in files.files_of(session, episode_id, kind)}  # fmt: skip
    assert stages == [
        ("convert", "completed"), ("align", "abandoned"),
        ("convert", "completed"), ("align", "completed"),
        ("validate", "completed"), ("upload", "completed"),
    ]  # fmt: skip
    processed = processing.data_dir / "processed" / "pick_cube"
    assert sorted(p.name for p in processed.iterdir()) == ["0000"]  # no staging dir left
    store = LocalObjectStore(processing.data_dir / LOCAL_STORE_DIR)
    prefix = f"raiden/sim-test/pick_cube/{episode_id}/"
    stored = {info.key for info in store.list(prefix)}
    manifests = {prefix + "raw/manifest.json", prefix + "processed/manifest.json"}
    assert stored == keys | manifests  # no object left over from the dead worker
