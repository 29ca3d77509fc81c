"""Dataset releases in SQL on both backends: selection, content keys, versions, the views."""

from __future__ import annotations

from datetime import timedelta

import pytest
from sqlalchemy import inspect, text
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import datasets, release_trust, releases, reviews
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState, Verdict
from raiden_platform.errors import AlreadyExistsError, NotFoundError, UserError
from tests.datasets.db_rows import add_uploaded, reconvert
from tests.fixtures.rows import T0, add_episode, seed_catalog

FMT, WRITER = "lerobot", "1"
PARAMS = {"fps": 30, "vcodec": "libsvtav1"}


def _seed(session: Session) -> list[Episode]:
    seed_catalog(session, tasks=("pick_cube", "stack"), teachers=("ada", "bob"))
    eps = [add_uploaded(session, i, f"{i:064x}") for i in range(3)]
    add_uploaded(session, 0, "f" * 64, task="stack")  # another task
    add_uploaded(session, 3, "e" * 64, verdict=Verdict.FAILURE)
    add_uploaded(session, 4, "d" * 64, teacher="bob")
    add_episode(session, 5)  # recorded, never processed
    return eps


def _plan(session: Session, name: str = "picks") -> releases.ReleasePlan:
    return releases.plan_release(session, name, FMT, PARAMS, WRITER)


def _publish(session: Session, plan: releases.ReleasePlan) -> None:
    rows = [releases.EpisodeRows(p, p * 10, p * 10 + 10, 10) for p in range(len(plan.episodes))]
    releases.publish_release(
        session,
        plan.release_id,
        uri=f"file:///x/{plan.version}",
        manifest_sha256="0" * 64,
        rows=rows,
        size_bytes=1,
        max_time_error_ns=5,
        filled_rows=0,
    )


def test_selection_filters(sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        eps = _seed(session)
        pick = datasets.Selection(tasks=("pick_cube",))
        assert [e.index for e in datasets.select_episodes(session, pick)] == [0, 1, 2, 4]
        by_ada = datasets.Selection(tasks=("pick_cube",), teachers=("ada",))
        assert [e.index for e in datasets.select_episodes(session, by_ada)] == [0, 1, 2]
        any_verdict = datasets.Selection(tasks=("pick_cube",), verdict=None, teachers=("ada",))
        assert [e.index for e in datasets.select_episodes(session, any_verdict)] == [0, 1, 2, 3]
        window = datasets.Selection(
            tasks=("pick_cube",), since=T0 + timedelta(minutes=1), until=T0 + timedelta(minutes=2)
        )
        assert [e.index for e in datasets.select_episodes(session, window)] == [1]
        edited = datasets.Selection(
            tasks=("stack",), exclude=(eps[1].id,), include=(eps[1].id, eps[2].id)
        )
        picked = datasets.select_episodes(session, edited)
        assert [(e.task, e.index) for e in picked] == [("stack", 0), ("pick_cube", 2)]  # by start
        assert picked[1].conversion_key == f"{2:064x}"


def test_same_selection_same_key_and_new_episode_new_version(
    sessions: sessionmaker[Session],
) -> None:
    with session_scope(sessions) as session:
        eps = _seed(session)
        picks = datasets.Selection(tasks=("pick_cube",), teachers=("ada",))
        datasets.create_dataset(session, "picks", picks)
        first = _plan(session)
        assert (first.version, first.up_to_date, first.resumed) == (1, False, False)
        again = _plan(session)  # still building: the same release is taken up again
        assert (again.release_id, again.resumed) == (first.release_id, True)
        _publish(session, first)
        unchanged = _plan(session)
        assert unchanged.up_to_date and unchanged.version == 1
        assert unchanged.content_key == first.content_key
        other_params = releases.plan_release(session, "picks", FMT, {**PARAMS, "fps": 15}, WRITER)
        assert other_params.content_key != first.content_key and other_params.version == 2
        releases.fail_release(session, other_params.release_id, "disk full")
        add_uploaded(session, 6, "a" * 64)
        grown = _plan(session)
        assert grown.version == 3 and len(grown.episodes) == 4
        # Only the new episode has an export key no earlier release has.
        assert set(grown.export_keys) - set(first.export_keys) == {grown.export_keys[-1]}
        _publish(session, grown)
        reconvert(session, eps[0], "b" * 64)
        session.get_one(Episode, eps[1].id).verdict = Verdict.FAILURE  # relabelled
        session.flush()
        changed = _plan(session)
        _publish(session, changed)
        diff = releases.diff_releases(session, "picks", 3, 4)
        assert [(c.change, c.label) for c in diff] == [
            ("reconverted", "pick_cube/0000"),
            ("removed", "pick_cube/0001"),
        ]
        # Old releases keep what they held.
        old = releases.release_episodes(session, first.release_id)
        assert (old[0].label, old[0].conversion_key) == ("pick_cube/0000", f"{0:064x}")
        view = session.execute(
            text(
                "SELECT version, change, episode_id FROM release_changes WHERE dataset = 'picks' "
                "ORDER BY version, change"
            )
        ).all()
        # v2 (other parameters, failed) holds v1's episodes; v3 adds one; v4 as above.
        assert [(v, c) for v, c, _ in view] == [(3, "added"), (4, "reconverted"), (4, "removed")]
        holders = releases.releases_with_episode(session, eps[0].id)
        assert [(h["version"], h["state"]) for h in holders] == [
            (1, "published"),
            (2, "failed"),
            (3, "published"),
            (4, "published"),
        ]
        assert holders[0]["row_from"] == 0 and holders[0]["row_to"] == 10
        assert releases.get_release(session, "picks").version == 4


def test_bad_input(sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        _seed(session)
        nowhere = datasets.Selection(tasks=("pick_cube",), rigs=("nowhere",))
        datasets.create_dataset(session, "empty", nowhere)
        with pytest.raises(AlreadyExistsError):
            datasets.create_dataset(session, "empty", datasets.Selection())
        with pytest.raises(NotFoundError, match="task 'nope'"):
            datasets.create_dataset(session, "x", datasets.Selection(tasks=("nope",)))
        with pytest.raises(UserError, match="no uploaded episode matches"):
            _plan(session, "empty")
        with pytest.raises(NotFoundError, match="empty"):
            releases.get_release(session, "empty")
        assert releases.parse_ref("picks@v3") == ("picks", 3)
        with pytest.raises(UserError):
            releases.parse_ref("picks@x")


def test_tables_and_views_exist(engine) -> None:  # type: ignore[no-untyped-def]
    names = inspect(engine)
    assert {"datasets", "dataset_releases", "dataset_release_episodes"} <= set(
        names.get_table_names()
    )
    assert {"episode_releases", "release_changes"} <= set(names.get_view_names())


def test_only_uploaded_episodes(sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        eps = _seed(session)
        session.get_one(Episode, eps[0].id).processing_state = ProcessingState.FAILED
        session.flush()
        picked = datasets.select_episodes(session, datasets.Selection(tasks=("pick_cube",)))
        assert [e.index for e in picked] == [1, 2, 4]


def test_curation_decides_what_new_releases_hold(sessions: sessionmaker[Session]) -> None:
    """Excluded in review: never in a new release, not even by --include; keep-ranges change
    the content key and that episode's export key only; old releases keep what they held."""
    with session_scope(sessions) as session:
        eps = _seed(session)
        picks = datasets.Selection(tasks=("pick_cube",), teachers=("ada",), include=(eps[2].id,))
        datasets.create_dataset(session, "picks", picks)
        first = _plan(session)
        assert [e.index for e in first.episodes] == [0, 1, 2]
        assert all(e.keep_ranges is None for e in first.episodes)
        _publish(session, first)
        reviews.review(session, eps[2].id, reviews.ReviewChange(excluded=True), reviewer="ada")
        reviews.review(session, eps[0].id, reviews.ReviewChange(keep_ranges=((2, 8),)),
                       reviewer="ada")  # fmt: skip
        curated = _plan(session)
        assert curated.version == 2 and curated.content_key != first.content_key
        assert [(e.index, e.keep_ranges) for e in curated.episodes] == [(0, ((2, 8),)), (1, None)]
        # The trimmed episode gets a new export; the untouched one reuses v1's.
        assert curated.export_keys[1] == first.export_keys[1]
        assert curated.export_keys[0] != first.export_keys[0]
        _publish(session, curated)
        diff = releases.diff_releases(session, "picks", 1, 2)
        assert [(c.change, c.label) for c in diff] == [
            ("removed", "pick_cube/0002"),
            ("trimmed", "pick_cube/0000"),
        ]
        old = releases.release_episodes(session, first.release_id)
        assert [e.label for e in old] == ["pick_cube/0000", "pick_cube/0001", "pick_cube/0002"]
        assert old[0].export_key == first.export_keys[0]
        # Another trim is another key; undoing every decision gives v1's content back.
        reviews.review(session, eps[0].id, reviews.ReviewChange(keep_ranges=((2, 9),)),
                       reviewer="ada")  # fmt: skip
        assert _plan(session).content_key not in (first.content_key, curated.content_key)
        reviews.review(session, eps[0].id, reviews.ReviewChange(keep_ranges=()), reviewer="ada")
        reviews.review(session, eps[2].id, reviews.ReviewChange(excluded=False), reviewer="ada")
        back = _plan(session)
        assert back.up_to_date and back.version == 1 and back.content_key == first.content_key


def test_a_build_trusts_a_published_position_only_with_the_same_part(
    sessions: sessionmaker[Session],
) -> None:
    """A published episode is trusted by a later build only when the part it joins now has
    the manifest the release was written from; a release recorded without it is not."""
    with session_scope(sessions) as session:
        _seed(session)
        datasets.create_dataset(session, "picks", datasets.Selection(tasks=("pick_cube",)))
        plan = _plan(session)
        keys = plan.export_keys
        digests = [f"{p + 10:064x}" for p in range(len(keys))]
        rows = [
            releases.EpisodeRows(p, p * 10, p * 10 + 10, 10, digests[p] if p else None)
            for p in range(len(keys))
        ]
        releases.publish_release(session, plan.release_id, uri="file:///x/1",
                                 manifest_sha256="0" * 64, rows=rows, size_bytes=1,
                                 max_time_error_ns=5, filled_rows=0)  # fmt: skip
        held = releases.release_episodes(session, plan.release_id)
        assert [e.export_key for e in held] == keys
        # Position 0 was recorded without a hash: decoded whatever its part is now.
        assert release_trust.positions_to_check(session, keys, digests) == [0]
        swapped = [digests[0], "f" * 64, *digests[2:]]  # position 1's part re-exported
        assert release_trust.positions_to_check(session, keys, swapped) == [0, 1]
        # Without parts (`raiden dataset verify PATH`): by export key, as before.
        assert release_trust.positions_to_check(session, keys) == []
        assert release_trust.positions_to_check(session, keys, digests,
                                                except_content_key=plan.content_key) == list(
            range(len(keys))
        )  # fmt: skip
