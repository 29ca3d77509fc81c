"""The database side of processing: claiming one given episode (exactly once, also when two
workers race for it), heartbeats, giving a claim back, stage runs and checks, file records."""

from __future__ import annotations

import threading
import uuid
from datetime import timedelta

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import episodes, files, processing, runs
from raiden_platform.db.claims import claim_episodes
from raiden_platform.db.engine import session_scope
from raiden_platform.db.files import FileRecord
from raiden_platform.db.models import Episode
from raiden_platform.db.runs import CheckRecord, RunOutcome, Stage
from raiden_platform.db.states import FileKind, ProcessingState, Verdict
from raiden_platform.db.types import utcnow
from tests.fixtures.rows import add_episode, seed_catalog

VERSION = "1.0"


def _seed(sessions: sessionmaker[Session], count: int = 1, **overrides: object) -> list[uuid.UUID]:
    with session_scope(sessions) as session:
        seed_catalog(session)
        return [add_episode(session, i, **overrides).id for i in range(count)]


def _claim(sessions: sessionmaker[Session], episode_id: uuid.UUID, worker: str,
           **kwargs: object) -> processing.ClaimOutcome:  # fmt: skip
    with session_scope(sessions) as session:
        return processing.claim_episode(
            session, episode_id, worker, stale_after_s=60, converter_version=VERSION, **kwargs
        )  # type: ignore[arg-type]


def _row(sessions: sessionmaker[Session], episode_id: uuid.UUID) -> Episode:
    with session_scope(sessions) as session:
        row = session.get_one(Episode, episode_id)
        session.expunge(row)
        return row


def test_a_ready_episode_is_claimed_once(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    first = _claim(sessions, episode_id, "w1")
    assert first.work is not None and first.work.label == "pick_cube/0000"
    assert first.work.attempt == 1 and first.work.claimed_by == "w1"
    second = _claim(sessions, episode_id, "w2")
    assert second.work is None and "w1 is processing it (queued)" in second.reason
    row = _row(sessions, episode_id)
    assert row.processing_state is ProcessingState.QUEUED and row.claimed_by == "w1"


def test_two_workers_racing_for_one_episode(sessions: sessionmaker[Session]) -> None:
    ids = _seed(sessions, 20)
    won: dict[str, list[uuid.UUID]] = {"w1": [], "w2": []}
    barrier = threading.Barrier(2)

    def race(worker: str) -> None:
        barrier.wait()
        for episode_id in ids:
            if _claim(sessions, episode_id, worker).work is not None:
                won[worker].append(episode_id)

    threads = [threading.Thread(target=race, args=(w,)) for w in won]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(won["w1"] + won["w2"]) == sorted(ids)  # every one, and none twice
    assert not set(won["w1"]) & set(won["w2"])


@pytest.mark.parametrize(
    ("overrides", "reason"),
    [({"verdict": Verdict.FAILURE}, "its verdict is failure"),
     ({"verdict": Verdict.PENDING}, "its verdict is pending")],
)  # fmt: skip
def test_not_ready_episodes_say_why(sessions: sessionmaker[Session], overrides: dict[str, object],
                                    reason: str) -> None:  # fmt: skip
    (episode_id,) = _seed(sessions, **overrides)
    outcome = _claim(sessions, episode_id, "w1")
    assert outcome.work is None and reason in outcome.reason
    assert _row(sessions, episode_id).attempt_count == 0


def test_done_episodes_need_force_or_a_new_converter(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    with session_scope(sessions) as session:
        session.get_one(Episode, episode_id).processing_state = ProcessingState.UPLOADED
        session.get_one(Episode, episode_id).converter_version = VERSION
    assert "already uploaded" in _claim(sessions, episode_id, "w1").reason
    with session_scope(sessions) as session:
        newer = processing.claim_episode(session, episode_id, "w1", stale_after_s=60,
                                         converter_version="2.0")  # fmt: skip
    assert newer.work is not None
    with session_scope(sessions) as session:
        session.get_one(Episode, episode_id).processing_state = ProcessingState.FAILED
        session.get_one(Episode, episode_id).claimed_by = None
    assert "use --reconvert" in _claim(sessions, episode_id, "w2").reason
    assert _claim(sessions, episode_id, "w2", force=True).work is not None


def test_a_stale_claim_is_taken_over_and_its_runs_closed(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    assert _claim(sessions, episode_id, "dead").work is not None
    with session_scope(sessions) as session:
        episodes.set_processing_state(session, episode_id, ProcessingState.CONVERTING,
                                      worker="dead")  # fmt: skip
        run_id = runs.start_run(session, episode_id, Stage.CONVERT, flow_run_id="f1",
                                converter_version=VERSION)  # fmt: skip
        session.get_one(Episode, episode_id).claimed_at = utcnow() - timedelta(seconds=61)
    taken = _claim(sessions, episode_id, "w2")
    assert taken.work is not None and taken.work.attempt == 2
    with session_scope(sessions) as session:
        (run,) = runs.runs_of(session, episode_id)
        assert run.id == run_id and run.outcome == RunOutcome.ABANDONED
        assert run.error == "taken over by w2" and run.finished_at is not None
        assert not processing.touch_claim(session, episode_id, "dead")  # the old holder lost it
        assert processing.touch_claim(session, episode_id, "w2")


def test_a_released_claim_is_ready_again_in_its_state(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    with session_scope(sessions) as session:
        assert claim_episodes(session, "w1", 1, stale_after_s=60) == [episode_id]
        for state in (ProcessingState.CONVERTING, ProcessingState.CONVERTED,
                      ProcessingState.VALIDATED):  # fmt: skip
            episodes.set_processing_state(session, episode_id, state, worker="w1")
        assert processing.release_in_flight(session, episode_id, "w1", "upload failed: down")
    row = _row(sessions, episode_id)
    assert row.processing_state is ProcessingState.VALIDATED and row.claimed_by is None
    assert row.processing_error == "upload failed: down"
    with session_scope(sessions) as session:
        assert processing.sweep_candidates(
            session, stale_after_s=60, converter_version=VERSION
        ) == [episode_id]
        assert claim_episodes(session, "w2", 1, stale_after_s=60) == [episode_id]


def test_adopting_a_claim_needs_it_to_be_ours(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    with session_scope(sessions) as session:
        claim_episodes(session, "sweep-1", 1, stale_after_s=60)
    with session_scope(sessions) as session:
        assert processing.adopt_claim(session, episode_id, "sweep-2").work is None
        assert processing.adopt_claim(session, episode_id, "sweep-1").work is not None


def test_checks_and_files_are_recorded_once(sessions: sessionmaker[Session]) -> None:
    (episode_id,) = _seed(sessions)
    checks = [CheckRecord("dropped_frames", True, "error", 0.0, 3.0, "none dropped"),
              CheckRecord("depth_valid_ratio", False, "warning", 0.4, 0.5, "sparse")]  # fmt: skip
    with session_scope(sessions) as session:
        run_id = runs.start_run(session, episode_id, Stage.VALIDATE, flow_run_id=None,
                                converter_version=VERSION)  # fmt: skip
        runs.store_checks(session, episode_id, run_id, checks)
        runs.store_checks(session, episode_id, run_id, checks)  # a retried task
        assert [c.name for c in runs.checks_of_run(session, run_id)] == [
            "dropped_frames",
            "depth_valid_ratio",
        ]
        records = [FileRecord("a.png", 3, "a" * 64), FileRecord("b.png", 4, "b" * 64)]
        files.record_files(session, episode_id, FileKind.PROCESSED, records)
        files.record_uploads(session, episode_id, FileKind.PROCESSED,
                             {"a.png": "k/a.png", "b.png": "k/b.png"})  # fmt: skip
        # b changed, c is new, a is gone: a's row goes, b forgets its upload, c has none.
        files.record_files(
            session,
            episode_id,
            FileKind.PROCESSED,
            [FileRecord("b.png", 5, "c" * 64), FileRecord("c.png", 1, "d" * 64)],
        )
        rows = {r.relative_path: r for r in files.files_of(session, episode_id, FileKind.PROCESSED)}
        assert set(rows) == {"b.png", "c.png"}
        assert rows["b.png"].s3_key is None and rows["b.png"].sha256 == "c" * 64
        with pytest.raises(ValueError, match=r"no processed file 'x\.png'"):
            files.record_uploads(session, episode_id, FileKind.PROCESSED, {"x.png": "k/x.png"})


def test_reprocess_candidates_by_task_and_time(sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        seed_catalog(session, tasks=("pick_cube", "stack"))
        old = add_episode(session, 0)
        new = add_episode(session, 5)
        other = add_episode(session, 1, task="stack")
        since = new.started_at
    with session_scope(sessions) as session:
        assert processing.reprocess_candidates(session, task="pick_cube", stale_after_s=60) == [
            old.id,
            new.id,
        ]
        assert processing.reprocess_candidates(
            session, task="pick_cube", since=since, stale_after_s=60
        ) == [new.id]
        assert other.id in processing.reprocess_candidates(session, stale_after_s=60)
