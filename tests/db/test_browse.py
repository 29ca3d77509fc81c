"""The console's list queries on both backends: filters, sort orders, pages, neighbours and
the next unreviewed episode."""

from __future__ import annotations

import functools
import uuid
from datetime import date, timedelta

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import browse, reviews
from raiden_platform.db.browse import ANY_CHECK, EpisodeQuery
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.runs import CheckRecord
from raiden_platform.db.states import ProcessingState, Verdict
from tests.fixtures.rows import T0, add_episode, seed_catalog, validation_run


@pytest.fixture
def ids(sessions: sessionmaker[Session]) -> list[uuid.UUID]:
    """Six episodes, oldest first: two tasks, two teachers, mixed verdicts and frames."""
    with session_scope(sessions) as session:
        seed_catalog(session, tasks=("pick_cube", "stack"), teachers=("ada", "bob"))
        made = []
        for i in range(6):
            episode = add_episode(
                session,
                i,
                task="pick_cube" if i % 2 == 0 else "stack",
                teacher="ada" if i < 3 else "bob",
                verdict=(Verdict.SUCCESS, Verdict.FAILURE, Verdict.PENDING)[i % 3],
                started_at=T0 + timedelta(days=i),
            )
            episode.processed_frame_count = None if i == 4 else 100 - i * 10
            session.flush()
            made.append(episode.id)
        return made


def _ids(session: Session, q: EpisodeQuery, **page: int) -> list[uuid.UUID]:
    return [row.episode_id for row in browse.list_episodes(session, q, **page)]


def test_filters_sorts_and_pages(sessions: sessionmaker[Session], ids: list[uuid.UUID]) -> None:
    with session_scope(sessions) as session:
        assert _ids(session, EpisodeQuery()) == ids[::-1]  # newest first
        assert _ids(session, EpisodeQuery(task="stack")) == [ids[5], ids[3], ids[1]]
        assert _ids(session, EpisodeQuery(teacher="bob", verdict=Verdict.SUCCESS)) == [ids[3]]
        day = (T0 + timedelta(days=2)).date()
        assert _ids(session, EpisodeQuery(since=day, until=day)) == [ids[2]]
        assert _ids(session, EpisodeQuery(since=date(2030, 1, 1))) == []
        assert _ids(session, EpisodeQuery(state=ProcessingState.NONE)) == ids[::-1]
        # Frames, largest first; the one without frames last.
        assert _ids(session, EpisodeQuery(sort="frames")) == [ids[i] for i in (0, 1, 2, 3, 5, 4)]
        ascending = EpisodeQuery(sort="task", descending=False)
        assert _ids(session, ascending) == [ids[i] for i in (0, 2, 4, 1, 3, 5)]
        assert _ids(session, EpisodeQuery(), offset=2, limit=2) == [ids[3], ids[2]]
        assert browse.count_episodes(session, EpisodeQuery(task="stack", teacher="bob")) == 2
        with pytest.raises(ValueError, match="unknown sort"):
            browse.list_episodes(session, EpisodeQuery(sort="colour"))


def test_reviewed_and_excluded_filters(
    sessions: sessionmaker[Session], ids: list[uuid.UUID]
) -> None:
    with session_scope(sessions) as session:
        reviews.review(session, ids[1], reviews.ReviewChange(excluded=True), reviewer="ada")
        assert _ids(session, EpisodeQuery(reviewed=True)) == [ids[1]]
        assert len(_ids(session, EpisodeQuery(reviewed=False))) == 5
        assert _ids(session, EpisodeQuery(excluded=True)) == [ids[1]]
        assert ids[1] not in _ids(session, EpisodeQuery(excluded=False))


def test_failed_checks_count_only_the_latest_validation(
    sessions: sessionmaker[Session], ids: list[uuid.UUID]
) -> None:
    with session_scope(sessions) as session:
        validate = functools.partial(validation_run, session)
        bad, good = CheckRecord("dropped_frames", False, "error", 4.0, 3.0, ""), CheckRecord(
            "dropped_frames", True, "error", 0.0, 3.0, "")  # fmt: skip
        validate(ids[0], bad)
        validate(ids[0], good)  # passed when run again
        validate(ids[2], bad, CheckRecord("joint_limits", False, "error", 1.0, 0.05, ""))
        validate(ids[3], CheckRecord("joint_limits", False, "error", 1.0, 0.05, ""))
        assert _ids(session, EpisodeQuery(failed_check="dropped_frames")) == [ids[2]]
        assert _ids(session, EpisodeQuery(failed_check="joint_limits")) == [ids[3], ids[2]]
        assert _ids(session, EpisodeQuery(failed_check=ANY_CHECK)) == [ids[3], ids[2]]
        rows = {
            r.episode_id: r.failed_checks for r in browse.list_episodes(session, EpisodeQuery())
        }
        assert (rows[ids[0]], rows[ids[2]], rows[ids[3]]) == (0, 2, 1)
        assert browse.check_names(session) == ["dropped_frames", "joint_limits"]


def test_neighbours_and_the_next_unreviewed(
    sessions: sessionmaker[Session], ids: list[uuid.UUID]
) -> None:
    newest_first = ids[::-1]
    with session_scope(sessions) as session:
        q = EpisodeQuery()
        assert browse.neighbours(session, q, newest_first[0]) == (None, newest_first[1])
        assert browse.neighbours(session, q, newest_first[2]) == (newest_first[1], newest_first[3])
        assert browse.neighbours(session, q, newest_first[-1]) == (newest_first[-2], None)
        frames = EpisodeQuery(sort="frames", descending=False)  # 50, 60, 70, ..., no frames first
        assert browse.neighbours(session, frames, ids[4]) == (None, ids[5])
        assert browse.neighbours(session, frames, ids[3]) == (ids[5], ids[2])
        stack = EpisodeQuery(task="stack")
        assert browse.neighbours(session, stack, ids[3]) == (ids[5], ids[1])
        assert browse.next_unreviewed(session, stack) == ids[5]
        reviews.review(session, ids[3], reviews.ReviewChange(note="seen"), reviewer="ada")
        assert browse.next_unreviewed(session, stack, after=ids[5]) == ids[1]
        assert browse.next_unreviewed(session, stack, after=ids[1]) == ids[5]  # wraps round
        for episode_id in (ids[5], ids[1]):
            reviews.review(session, episode_id, reviews.ReviewChange(note="seen"), reviewer="ada")
        assert browse.next_unreviewed(session, stack, after=ids[1]) is None
        assert session.get(Episode, ids[3]) is not None
