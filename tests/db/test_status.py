from __future__ import annotations

import pytest
from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.sql import TableClause

from raiden_platform.db import catalog, episodes, status, tables
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import ProcessingRun, ValidationCheck
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from tests.fixtures.rows import add_episode, seed_catalog


@pytest.fixture
def populated(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    with session_scope(sessions) as session:
        seed_catalog(session, tasks=("pick_cube", "stack"), teachers=("ada", "bo"))
        for i in range(5):
            add_episode(session, i)
        add_episode(session, 5, verdict=Verdict.FAILURE, teacher="bo")
        add_episode(session, 6, verdict=Verdict.PENDING)
        add_episode(session, 0, task="stack", recording_state=RecordingState.INCOMPLETE)
    return sessions


def _run_with_checks(session: Session, episode_id: object, results: list[bool]) -> None:
    run = ProcessingRun(episode_id=episode_id, stage="validate", outcome="succeeded")
    session.add(run)
    session.flush()
    for n, passed in enumerate(results):
        session.add(
            ValidationCheck(
                episode_id=episode_id,
                processing_run_id=run.id,
                name=f"check_{n}",
                passed=passed,
                message="",
            )
        )
    session.flush()


def test_newest_first_with_limit_and_filters(populated: sessionmaker[Session]) -> None:
    with session_scope(populated) as session:
        rows = status.list_status(session, limit=3)
        assert [r.created_at for r in rows] == sorted((r.created_at for r in rows), reverse=True)
        assert len(rows) == 3
        assert status.count_status(session) == 8
        only_stack = status.StatusFilter(task="stack")
        assert [r.task for r in status.list_status(session, only_stack)] == ["stack"]
        failures = status.StatusFilter(verdict=Verdict.FAILURE)
        assert [r.teacher for r in status.list_status(session, failures)] == ["bo"]
        incomplete = status.StatusFilter(state=RecordingState.INCOMPLETE)
        assert status.count_status(session, incomplete) == 1
        unprocessed = status.StatusFilter(state=ProcessingState.NONE, task="pick_cube")
        assert status.count_status(session, unprocessed) == 7
        assert len(status.list_status(session, limit=None)) == 8


def test_failed_checks_count_only_the_latest_run(populated: sessionmaker[Session]) -> None:
    with session_scope(populated) as session:
        episode = episodes.resolve_episode(session, "pick_cube/1")
        _run_with_checks(session, episode.id, [False, False, True])
        (row,) = [r for r in status.list_status(session, limit=None) if r.episode_id == episode.id]
        assert row.failed_checks == 2
        _run_with_checks(session, episode.id, [True, False, True])
        (row,) = [r for r in status.list_status(session, limit=None) if r.episode_id == episode.id]
        assert row.failed_checks == 1
        others = [r for r in status.list_status(session, limit=None) if r.episode_id != episode.id]
        assert all(r.failed_checks == 0 for r in others)


def test_task_summary_counts(populated: sessionmaker[Session]) -> None:
    with session_scope(populated) as session:
        episode = episodes.resolve_episode(session, "pick_cube/2")
        episodes.set_processing_state(session, episode.id, ProcessingState.QUEUED)
        summaries = {s.task: s for s in status.task_summaries(session)}
    pick = summaries["pick_cube"]
    assert (pick.episodes, pick.success, pick.failure, pick.pending) == (7, 5, 1, 1)
    assert (pick.unprocessed, pick.in_progress, pick.uploaded, pick.failed) == (6, 1, 0, 0)
    stack = summaries["stack"]
    assert (stack.episodes, stack.incomplete_or_discarded) == (1, 1)


def test_summary_agrees_with_the_view(populated: sessionmaker[Session]) -> None:
    with session_scope(populated) as session:
        catalog.add_task(session, "empty_task", "no episodes yet")
        first = episodes.resolve_episode(session, "pick_cube/0")
        episodes.set_processing_state(session, first.id, ProcessingState.QUEUED)
        episodes.set_processing_state(session, first.id, ProcessingState.FAILED, error="x")
        computed = status.task_summaries(session)
        assert computed == status.task_summaries_from_view(session)
        assert [s.task for s in computed] == ["empty_task", "pick_cube", "stack"]
        assert computed[0].episodes == 0 and computed[0].last_recorded_at is None
        assert computed[1].failed == 1
        assert status.task_summaries(session, "stack") == [computed[2]]


def test_views_answer_hand_written_sql(populated: sessionmaker[Session]) -> None:
    with session_scope(populated) as session:
        count = session.execute(
            text(
                "SELECT count(*) FROM episode_status"
                " WHERE task = 'pick_cube' AND verdict = 'success'"
            )
        ).scalar_one()
        assert count == 5
        row = session.execute(
            text("SELECT task, success, failure FROM task_summary WHERE task = 'stack'")
        ).one()
        assert tuple(row) == ("stack", 1, 0)  # the incomplete one was marked success


def test_parse_state_accepts_both_machines() -> None:
    assert status.parse_state("uploaded") is ProcessingState.UPLOADED
    assert status.parse_state("incomplete") is RecordingState.INCOMPLETE
    with pytest.raises(ValueError, match="one of"):
        status.parse_state("done")


def test_json_rows_are_plain(populated: sessionmaker[Session]) -> None:
    import json

    with session_scope(populated) as session:
        rows = status.list_status(session, limit=1)
        summaries = status.task_summaries(session)
    json.dumps([r.to_json() for r in rows] + [s.to_json() for s in summaries])


@pytest.mark.parametrize("handle", [status.EPISODES, status.TASKS], ids=lambda t: t.name)
def test_the_light_handles_agree_with_the_tables(handle: TableClause) -> None:
    """status reads `episodes` and `tasks` through handles of a few columns; each is a column
    of the real table, of the same Python type (an enum column reads as its string)."""
    real = tables.METADATA.tables[handle.name]
    for light in handle.columns:
        column = real.c[light.name]
        assert issubclass(column.type.python_type, light.type.python_type), light.name
