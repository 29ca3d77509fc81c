"""The episode list people review from: filters, sort orders, pages, neighbours in that order
and the next episode nobody has reviewed. Read only; the console (`raiden_platform.web`) and
any other reader share these queries."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import UTC, date, datetime, time, timedelta
from typing import Any

from sqlalchemy import ColumnElement, false, func, literal, not_, select, true, tuple_
from sqlalchemy.orm import Session, aliased
from sqlalchemy.sql import Select, literal_column

from raiden_platform.db.models import Episode, Rig, Task, Teacher, ValidationCheck
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict

ANY_CHECK = "*"  # failed_check: any check of the latest validation run failed


@dataclass(frozen=True, slots=True)
class EpisodeQuery:
    """A filtered, sorted episode list. Every field None means no filter on it."""

    task: str | None = None
    verdict: Verdict | None = None
    state: ProcessingState | RecordingState | None = None
    teacher: str | None = None
    rig: str | None = None
    since: date | None = None  # recorded (started) on or after this day (UTC)
    until: date | None = None  # recorded (started) on or before this day (UTC)
    failed_check: str | None = None  # a check name, or ANY_CHECK
    reviewed: bool | None = None
    excluded: bool | None = None
    sort: str = "recorded"
    descending: bool = True


# The constants are SQL text, not bound parameters: only an ORDER BY that spells the
# expression as an index does (`ix_episodes_sort_frames`, `..._duration`) can use it.
FRAMES_KEY = func.coalesce(Episode.processed_frame_count, literal_column("-1"))
DURATION_KEY = func.coalesce(Episode.duration_s, literal_column("-1.0"))


def _sort_keys() -> dict[str, tuple[Any, ...]]:
    # No NULLs in a key, so "before" and "after" an episode are plain tuple comparisons.
    return {
        "recorded": (Episode.created_at,),
        "started": (func.coalesce(Episode.started_at, Episode.created_at),),
        "task": (Task.name, Episode.episode_index),
        "teacher": (Teacher.name, Episode.created_at),
        "rig": (Rig.name, Episode.created_at),
        "verdict": (Episode.verdict, Episode.created_at),
        "state": (Episode.processing_state, Episode.created_at),
        "frames": (FRAMES_KEY,),
        "duration": (DURATION_KEY,),
    }


SORTS = tuple(_sort_keys())


@dataclass(frozen=True, slots=True)
class EpisodeRow:
    episode_id: uuid.UUID
    task: str
    episode_index: int
    teacher: str
    rig: str
    verdict: Verdict
    recording_state: RecordingState
    processing_state: ProcessingState
    frames: int | None
    duration_s: float | None
    excluded: bool
    keep_ranges: list[list[int]] | None
    review_revision: int
    started_at: datetime | None
    created_at: datetime
    failed_checks: int = 0

    @property
    def label(self) -> str:
        return f"{self.task}/{self.episode_index:04d}"


def _day_start(day: date) -> datetime:
    return datetime.combine(day, time(), tzinfo=UTC)


def latest_run_failures(name: str | None = None) -> Select[Any]:
    """Episode ids with a failed check (named `name`, or any) in their latest validation run,
    the run `episode_status.failed_checks` counts."""
    check, newer = aliased(ValidationCheck), aliased(ValidationCheck)
    latest = (
        select(func.max(newer.processing_run_id))
        .where(newer.episode_id == check.episode_id)
        .scalar_subquery()
    )
    query = select(check.episode_id).where(not_(check.passed),
                                           check.processing_run_id == latest)  # fmt: skip
    return query.where(check.name == name) if name is not None else query


def _conditions(q: EpisodeQuery) -> list[ColumnElement[bool]]:
    where: list[ColumnElement[bool]] = []
    if q.task is not None:
        where.append(Task.name == q.task)
    if q.teacher is not None:
        where.append(Teacher.name == q.teacher)
    if q.rig is not None:
        where.append(Rig.name == q.rig)
    if q.verdict is not None:
        where.append(Episode.verdict == q.verdict)
    if isinstance(q.state, ProcessingState):
        where.append(Episode.processing_state == q.state)
    elif isinstance(q.state, RecordingState):
        where.append(Episode.recording_state == q.state)
    # The day it was recorded; an imported recording was registered later than that.
    recorded = func.coalesce(Episode.started_at, Episode.created_at)
    if q.since is not None:
        where.append(recorded >= _day_start(q.since))
    if q.until is not None:
        where.append(recorded < _day_start(q.until + timedelta(days=1)))
    if q.failed_check is not None:
        name = None if q.failed_check == ANY_CHECK else q.failed_check
        where.append(Episode.id.in_(latest_run_failures(name)))
    if q.reviewed is not None:
        where.append(Episode.review_revision > 0 if q.reviewed else Episode.review_revision == 0)
    if q.excluded is not None:
        where.append(Episode.excluded == (true() if q.excluded else false()))
    return where


def _joined(query: Select[Any]) -> Select[Any]:
    return (
        query.join(Task, Task.id == Episode.task_id)
        .join(Teacher, Teacher.id == Episode.teacher_id)
        .join(Rig, Rig.id == Episode.rig_id)
    )


_ROW_COLUMNS: tuple[Any, ...] = (
    Episode.id.label("episode_id"), Task.name.label("task"), Episode.episode_index,
    Teacher.name.label("teacher"), Rig.name.label("rig"), Episode.verdict,
    Episode.recording_state, Episode.processing_state,
    Episode.processed_frame_count.label("frames"), Episode.duration_s, Episode.excluded,
    Episode.keep_ranges, Episode.review_revision, Episode.started_at, Episode.created_at,
)  # fmt: skip


def _key(q: EpisodeQuery) -> tuple[Any, ...]:
    if q.sort not in SORTS:
        raise ValueError(f"unknown sort {q.sort!r} (one of: {', '.join(SORTS)})")
    return (*_sort_keys()[q.sort], Episode.id)


def _ordered(query: Select[Any], key: tuple[Any, ...], descending: bool) -> Select[Any]:
    return query.order_by(*(k.desc() if descending else k.asc() for k in key))


def page_ids(q: EpisodeQuery, *, offset: int = 0, limit: int = 50) -> Select[Any]:
    """The ids of one page of list `q`, sorted and cut on the episodes table alone (joining
    the catalogue only when the sort or a filter names it)."""
    ids = select(Episode.id).where(*_conditions(q))
    if q.sort in ("task", "teacher", "rig") or q.task or q.teacher or q.rig:
        ids = _joined(ids)
    return _ordered(ids, _key(q), q.descending).offset(offset).limit(limit)


def list_episodes(
    session: Session, q: EpisodeQuery, *, offset: int = 0, limit: int = 50
) -> list[EpisodeRow]:
    """One page of the list, with each row's failed-check count (latest validation run).

    Two steps: the page's ids, sorted and cut on the episodes table alone (joining the
    catalogue only when the sort or a filter names it), then their rows. A sort no index
    serves then orders narrow rows instead of every episode's whole joined row."""
    page = list(session.scalars(page_ids(q, offset=offset, limit=limit)))
    if not page:
        return []
    query = _joined(select(*_ROW_COLUMNS)).where(Episode.id.in_(page))
    by_id = {row.episode_id: EpisodeRow(**row._asdict()) for row in session.execute(query)}
    rows = [by_id[episode_id] for episode_id in page]
    failures = failed_counts(session, [r.episode_id for r in rows])
    return [replace(r, failed_checks=failures.get(r.episode_id, 0)) for r in rows]


def failed_counts(session: Session, episode_ids: Sequence[uuid.UUID]) -> dict[uuid.UUID, int]:
    """Failed checks of each episode's latest validation run (absent: none failed)."""
    if not episode_ids:
        return {}
    check, newer = aliased(ValidationCheck), aliased(ValidationCheck)
    latest = (
        select(func.max(newer.processing_run_id))
        .where(newer.episode_id == check.episode_id)
        .scalar_subquery()
    )
    query = (
        select(check.episode_id, func.count())
        .where(check.episode_id.in_(list(episode_ids)), not_(check.passed),
               check.processing_run_id == latest)
        .group_by(check.episode_id)
    )  # fmt: skip
    return {episode_id: int(n) for episode_id, n in session.execute(query)}


def count_episodes(session: Session, q: EpisodeQuery) -> int:
    query = select(func.count()).select_from(Episode)
    if q.task is not None or q.teacher is not None or q.rig is not None:
        query = _joined(query)
    return int(session.scalar(query.where(*_conditions(q))) or 0)


def _position(session: Session, q: EpisodeQuery, episode_id: uuid.UUID) -> tuple[Any, ...] | None:
    key = _key(q)
    row = session.execute(_joined(select(*key)).where(Episode.id == episode_id)).one_or_none()
    return None if row is None else tuple(row)


def neighbours(
    session: Session, q: EpisodeQuery, episode_id: uuid.UUID
) -> tuple[uuid.UUID | None, uuid.UUID | None]:
    """The episodes before and after `episode_id` in the list `q` (None at either end). An
    episode the filters leave out (reviewed away from them, say) still has neighbours: those
    around the place it would sort to."""
    here = _position(session, q, episode_id)
    if here is None:
        return None, None
    return (
        _step(session, q, tuple(here), forward=False),
        _step(session, q, tuple(here), forward=True),
    )


def _step(
    session: Session,
    q: EpisodeQuery,
    here: tuple[Any, ...],
    *,
    forward: bool,
    unreviewed: bool = False,
) -> uuid.UUID | None:
    key = _key(q)
    # "After" in a descending list means a smaller key.
    smaller = forward == q.descending
    # Bound with the keys' own types, so a datetime compares as the backend stores it.
    bound = tuple_(*(literal(value, type_=k.type) for k, value in zip(key, here, strict=True)))
    beyond = tuple_(*key) < bound if smaller else tuple_(*key) > bound
    query = _joined(select(Episode.id)).where(*_conditions(q), beyond)
    if unreviewed:
        query = query.where(Episode.review_revision == 0)
    found: uuid.UUID | None = session.scalar(_ordered(query, key, descending=smaller).limit(1))
    return found


def next_unreviewed(
    session: Session, q: EpisodeQuery, after: uuid.UUID | None = None
) -> uuid.UUID | None:
    """The first episode of list `q` that nobody has reviewed: after `after` if given (and
    in the list), else from the top; wrapping round to the top when nothing follows."""
    if after is not None:
        here = _position(session, q, after)
        if here is not None:
            found = _step(session, q, tuple(here), forward=True, unreviewed=True)
            if found is not None:
                return found
    query = _joined(select(Episode.id)).where(*_conditions(q), Episode.review_revision == 0)
    first: uuid.UUID | None = session.scalar(_ordered(query, _key(q), q.descending).limit(1))
    return first


def check_names(session: Session) -> list[str]:
    """The names of the validation checks ever stored (for the failed-check filter)."""
    return list(
        session.scalars(select(ValidationCheck.name).distinct().order_by(ValidationCheck.name))
    )


def catalogue_names(session: Session) -> dict[str, list[str]]:
    """Task, teacher and rig names, for the filters' choices."""
    return {
        "task": list(session.scalars(select(Task.name).order_by(Task.name))),
        "teacher": list(session.scalars(select(Teacher.name).order_by(Teacher.name))),
        "rig": list(session.scalars(select(Rig.name).order_by(Rig.name))),
    }
