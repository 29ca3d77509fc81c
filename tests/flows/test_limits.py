"""The lab's limits in one process (flows/limits.py): an episode waits for a `raiden-episodes`
slot before its first stage, with its claim held; a sweep that finds another one running does
nothing. The peak number of episodes in flight across workers is measured by the work-pool
test (tests/flows/test_work_pool.py)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest
from prefect.client.orchestration import get_client
from prefect.concurrency.sync import concurrency

from flows.limits import EPISODE_LIMIT, SWEEP_LIMIT, ensure_limit
from flows.process_episode import process_episode
from flows.sweep import sweep
from raiden_platform.db import runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState
from tests.flows.conftest import Processing

pytestmark = pytest.mark.parametrize("backend", ["sqlite"], indirect=True)


def _slots(name: str) -> int:
    with get_client(sync_client=True) as client:
        return int(client.read_global_concurrency_limit_by_name(name).limit)


def test_an_episode_waits_for_a_slot_with_its_claim_held(processing: Processing) -> None:
    ensure_limit(EPISODE_LIMIT, 2)
    target = processing.episodes[0]
    result: dict[str, Any] = {}
    with concurrency(EPISODE_LIMIT, occupy=_slots(EPISODE_LIMIT), strict=True):  # all of them
        runner = threading.Thread(target=lambda: result.update(process_episode(str(target))))
        runner.start()
        deadline = time.monotonic() + 30
        while processing.episode(target).processing_state is not ProcessingState.QUEUED:
            assert time.monotonic() < deadline, "the run never claimed the episode"
            time.sleep(0.2)
        time.sleep(3.0)  # plenty for a free slot: the run would have begun converting
        episode = processing.episode(target)
        assert episode.processing_state is ProcessingState.QUEUED and episode.claimed_by
        with session_scope(processing.sessions) as session:
            assert runs.runs_of(session, target) == []  # no stage has begun
    runner.join(120)
    assert result.get("outcome") == "uploaded", result


def test_a_sweep_does_nothing_while_another_runs(processing: Processing) -> None:
    ensure_limit(SWEEP_LIMIT, 1)
    with concurrency(SWEEP_LIMIT, occupy=1, strict=True):  # the other sweep
        assert sweep() == {}
    for episode_id in processing.episodes:
        assert processing.episode(episode_id).processing_state is ProcessingState.NONE
