"""Review changes, their history and compare-and-set, on both backends."""

from __future__ import annotations

import pytest
from sqlalchemy import select, text
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import reviews
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeReview
from raiden_platform.db.reviews import ReviewChange, format_keep_ranges, parse_keep_ranges
from raiden_platform.db.states import RecordingState, Verdict
from raiden_platform.errors import StaleReviewError, StateTransitionError, UserError
from tests.fixtures.rows import add_episode, seed_catalog


@pytest.fixture
def episode_id(sessions: sessionmaker[Session]):  # type: ignore[no-untyped-def]
    with session_scope(sessions) as session:
        seed_catalog(session)
        episode = add_episode(session, 0, verdict=Verdict.PENDING)
        episode.processed_frame_count = 100
        return episode.id


def test_a_review_writes_each_changed_field_with_who_and_old_and_new(
    sessions: sessionmaker[Session], episode_id
) -> None:  # type: ignore[no-untyped-def]
    with session_scope(sessions) as session:
        written = reviews.review(
            session,
            episode_id,
            ReviewChange(
                verdict=Verdict.SUCCESS,
                note="  grasp slips at 3 s  ",
                excluded=True,
                keep_ranges=((10, 90),),
            ),
            reviewer="ada",
            expected_revision=0,
        )
    assert [(e.field, e.old_value, e.new_value) for e in written] == [
        ("verdict", "pending", "success"),
        ("excluded", "false", "true"),
        ("keep_ranges", "all", "10:90"),
        ("note", None, "grasp slips at 3 s"),
    ]
    assert {e.reviewer for e in written} == {"ada"} and {e.revision for e in written} == {1}
    with session_scope(sessions) as session:
        episode = session.get(Episode, episode_id)
        assert episode is not None
        assert (episode.verdict, episode.excluded, episode.keep_ranges) == (
            Verdict.SUCCESS,
            True,
            [[10, 90]],
        )
        assert episode.review_revision == 1
        # The history as people query it by hand.
        rows = session.execute(
            text(
                "SELECT field, old_value, new_value, reviewer FROM episode_reviews "
                "WHERE episode_id = :id ORDER BY id"
            ),
            {"id": str(episode_id)},
        ).all()
        assert [tuple(r) for r in rows] == [
            (e.field, e.old_value, e.new_value, "ada") for e in written
        ]
        assert [e.field for e in reviews.history(session, episode_id)] == [
            "note",
            "keep_ranges",
            "excluded",
            "verdict",
        ]


def test_a_stale_form_changes_nothing(sessions: sessionmaker[Session], episode_id) -> None:  # type: ignore[no-untyped-def]
    with session_scope(sessions) as session:
        reviews.review(
            session,
            episode_id,
            ReviewChange(verdict=Verdict.FAILURE),
            reviewer="bob",
            expected_revision=0,
        )
    with (
        pytest.raises(StaleReviewError, match="reviewed again by bob"),
        session_scope(sessions) as session,
    ):
        reviews.review(
            session,
            episode_id,
            ReviewChange(verdict=Verdict.SUCCESS, note="x"),
            reviewer="ada",
            expected_revision=0,
        )
    with session_scope(sessions) as session:
        episode = session.get(Episode, episode_id)
        assert episode is not None and episode.verdict is Verdict.FAILURE
        assert len(reviews.history(session, episode_id)) == 1


def test_the_compare_and_set_holds_against_a_writer_in_between(
    sessions: sessionmaker[Session], episode_id
) -> None:  # type: ignore[no-untyped-def]
    """Another transaction bumps the revision after this one read it: the UPDATE matches no
    row, so nothing is written."""
    with session_scope(sessions) as session:
        episode = session.get(Episode, episode_id)
        assert episode is not None
    real_get = reviews._current

    def get_then_interfere(session: Session, wanted):  # type: ignore[no-untyped-def]
        found = real_get(session, wanted)
        reviews._current = real_get  # type: ignore[assignment]  # once
        with session_scope(sessions) as other:
            reviews.review(other, wanted, ReviewChange(note="first"), reviewer="bob")
        return found

    if sessions.kw["bind"].dialect.name == "sqlite":
        pytest.skip("SQLite's write lock (BEGIN IMMEDIATE) serialises the two transactions")
    reviews._current = get_then_interfere  # type: ignore[assignment]
    try:
        with pytest.raises(StaleReviewError), session_scope(sessions) as session:
            reviews.review(
                session, episode_id, ReviewChange(verdict=Verdict.SUCCESS), reviewer="ada"
            )
    finally:
        reviews._current = real_get  # type: ignore[assignment]
    with session_scope(sessions) as session:
        assert [e.new_value for e in reviews.history(session, episode_id)] == ["first"]
        episode = session.get(Episode, episode_id)
        assert episode is not None and episode.verdict is Verdict.PENDING


def test_the_state_machine_refuses_a_verdict_on_a_discarded_episode(
    sessions: sessionmaker[Session],
) -> None:
    with session_scope(sessions) as session:
        seed_catalog(session)
        gone = add_episode(session, 0, recording_state=RecordingState.DISCARDED).id
    with pytest.raises(StateTransitionError), session_scope(sessions) as session:
        reviews.review(
            session, gone, ReviewChange(verdict=Verdict.FAILURE, note="n"), reviewer="ada"
        )
    with session_scope(sessions) as session:
        assert reviews.history(session, gone) == []
        assert session.scalar(select(Episode.review_revision).where(Episode.id == gone)) == 0


def test_no_change_writes_nothing(sessions: sessionmaker[Session], episode_id) -> None:  # type: ignore[no-untyped-def]
    with session_scope(sessions) as session:
        same = ReviewChange(verdict=Verdict.PENDING, excluded=False, keep_ranges=(), note="  ")
        assert reviews.review(session, episode_id, same, reviewer="ada") == []
        assert session.scalar(select(EpisodeReview.id)) is None


def test_keep_ranges_clear_again_and_bad_ones_are_refused(
    sessions: sessionmaker[Session], episode_id
) -> None:  # type: ignore[no-untyped-def]
    with session_scope(sessions) as session:
        reviews.review(
            session, episode_id, ReviewChange(keep_ranges=((0, 10), (20, 30))), reviewer="ada"
        )
        cleared = reviews.review(session, episode_id, ReviewChange(keep_ranges=()), reviewer="ada")
        assert [(e.old_value, e.new_value) for e in cleared] == [("0:10,20:30", "all")]
    for bad in (((10, 5),), ((0, 200),), ((5, 10), (0, 6))):
        with pytest.raises(UserError), session_scope(sessions) as session:
            reviews.review(session, episode_id, ReviewChange(keep_ranges=bad), reviewer="ada")


def test_curation_of_says_what_datasets_keep(sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        seed_catalog(session)
        ids = [add_episode(session, i).id for i in range(3)]
        for episode_id in ids:
            session.get(Episode, episode_id).processed_frame_count = 50  # type: ignore[union-attr]
        reviews.review(session, ids[1], ReviewChange(excluded=True), reviewer="ada")
        reviews.review(
            session, ids[2], ReviewChange(keep_ranges=((5, 8), (40, 50))), reviewer="ada"
        )
    with session_scope(sessions) as session:
        found = reviews.curation_of(session, [*ids, ids[0]])
    assert set(found) == set(ids)
    assert found[ids[0]].kept_frames(50) == list(range(50))
    assert found[ids[1]].excluded and found[ids[1]].kept_frames(50) == []
    assert found[ids[2]].keep_ranges == ((5, 8), (40, 50))
    assert found[ids[2]].kept_frames(50) == [5, 6, 7, *range(40, 50)]


@pytest.mark.parametrize(
    ("text_in", "frames", "expected"),
    [
        ("", 100, None),
        ("all", None, None),
        ("0:100", 100, None),
        ("12:480, 500:", 900, ((12, 480), (500, 900))),
        (":30 30:60", None, ((0, 60),)),
        ("70:80,10:20", None, ((10, 20), (70, 80))),
    ],
)
def test_parse_keep_ranges(text_in: str, frames: int | None, expected: object) -> None:
    assert parse_keep_ranges(text_in, frames) == expected


@pytest.mark.parametrize(
    ("text_in", "message"),
    [
        ("5", "not START:STOP"),
        ("a:b", "not START:STOP"),
        ("9:3", "empty"),
        ("3:3", "empty"),
        ("0:101", "ends after the last frame"),
        ("0:10,5:20", "overlap"),
        ("10:", "frame count is unknown"),
        (",".join(f"{i}:{i + 1}" for i in range(0, 200, 2)), "at most 64"),
    ],
)
def test_bad_keep_ranges_say_why(text_in: str, message: str) -> None:
    frames = None if "unknown" in message else 100
    with pytest.raises(UserError, match=message):
        parse_keep_ranges(text_in, frames)


def test_keep_ranges_round_trip_as_text() -> None:
    assert format_keep_ranges(parse_keep_ranges("1:2,4:9")) == "1:2,4:9"
    assert format_keep_ranges(None) == "all"


def test_a_mapped_episode_the_session_holds_reads_the_review(
    sessions: sessionmaker[Session], episode_id
) -> None:  # type: ignore[no-untyped-def]
    """review() writes through the Core tables; an Episode already loaded in the session is
    refreshed, as the console's form handler reads it after the change."""
    with session_scope(sessions) as session:
        episode = session.get(Episode, episode_id)
        assert episode is not None and episode.verdict is Verdict.PENDING
        reviews.review(session, episode_id, ReviewChange(verdict=Verdict.SUCCESS), reviewer="ada")
        assert (episode.verdict, episode.review_revision) == (Verdict.SUCCESS, 1)
