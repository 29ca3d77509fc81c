"""Read side for people: the `episode_status` and `task_summary` views, filtered.

It reads the views and tables through light handles (`table()` and `column()`, the columns
it reads, of the types `db/tables.py` gives them; a test checks they agree), not the mapped
classes nor the full tables: the same SQL, and `raiden status` then builds neither, which
costs more than its queries."""

from __future__ import annotations

import uuid
from collections.abc import Iterable, Sequence
from datetime import datetime
from typing import Any, NamedTuple, cast

from sqlalchemy import Float, Integer, String, column, func, select, table, text
from sqlalchemy.orm import Session
from sqlalchemy.sql import Select

from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import UtcDateTime, UuidString

# Typed handles on the views created by the migrations.
EPISODE_STATUS = table(
    "episode_status",
    column("episode_id", UuidString()),
    column("task", String()),
    column("episode_index", Integer()),
    column("teacher", String()),
    column("rig", String()),
    column("verdict", String()),
    column("recording_state", String()),
    column("processing_state", String()),
    column("robot_frames", Integer()),
    column("frames", Integer()),
    column("duration_s", Float()),
    column("failed_checks", Integer()),
    column("processing_error", String()),
    column("s3_uri", String()),
    column("raw_path", String()),
    column("processed_path", String()),
    column("started_at", UtcDateTime()),
    column("ended_at", UtcDateTime()),
    column("created_at", UtcDateTime()),
    column("updated_at", UtcDateTime()),
)

#: The columns of `db.tables.EPISODES` and `TASKS` that the counts and summaries read.
EPISODES = table(
    "episodes",
    column("task_id", Integer()),
    column("verdict", String()),
    column("recording_state", String()),
    column("processing_state", String()),
    column("created_at", UtcDateTime()),
)
TASKS = table("tasks", column("id", Integer()), column("name", String()))

TASK_SUMMARY = table(
    "task_summary",
    *(
        column(name, Integer())
        for name in (
            "episodes",
            "success",
            "failure",
            "pending",
            "incomplete_or_discarded",
            "unprocessed",
            "in_progress",
            "uploaded",
            "failed",
        )
    ),
    column("task", String()),
    column("last_recorded_at", UtcDateTime()),
)


class StatusFilter(NamedTuple):
    task: str | None = None
    verdict: Verdict | None = None
    # A processing state (none, queued, ...) or a recording state (recorded, incomplete, ...):
    # the two sets of names do not overlap.
    state: ProcessingState | RecordingState | None = None


NO_FILTER = StatusFilter()


def parse_state(value: str) -> ProcessingState | RecordingState:
    for enum in (ProcessingState, RecordingState):
        try:
            return enum(value)
        except ValueError:
            continue
    names = [s.value for s in (*ProcessingState, *RecordingState)]
    raise ValueError(f"unknown state {value!r} (one of: {', '.join(names)})")


class EpisodeStatus(NamedTuple):
    episode_id: uuid.UUID
    task: str
    episode_index: int
    teacher: str
    rig: str
    verdict: str
    recording_state: str
    processing_state: str
    robot_frames: int | None
    frames: int | None
    duration_s: float | None
    failed_checks: int
    processing_error: str | None
    s3_uri: str | None
    raw_path: str
    processed_path: str | None
    started_at: datetime | None
    ended_at: datetime | None
    created_at: datetime
    updated_at: datetime

    def to_json(self) -> dict[str, Any]:
        out = self._asdict()
        out["episode_id"] = str(self.episode_id)
        for key, value in out.items():
            if isinstance(value, datetime):
                out[key] = value.isoformat()
        return out


class TaskSummary(NamedTuple):
    task: str
    episodes: int
    success: int
    failure: int
    pending: int
    incomplete_or_discarded: int
    unprocessed: int
    in_progress: int
    uploaded: int
    failed: int
    last_recorded_at: datetime | None

    def to_json(self) -> dict[str, Any]:
        out = self._asdict()
        if self.last_recorded_at is not None:
            out["last_recorded_at"] = self.last_recorded_at.isoformat()
        return out


def _filtered(query: Select[Any], filt: StatusFilter) -> Select[Any]:
    view = EPISODE_STATUS.c
    if filt.task is not None:
        query = query.where(view.task == filt.task)
    if filt.verdict is not None:
        query = query.where(view.verdict == filt.verdict.value)
    if isinstance(filt.state, ProcessingState):
        query = query.where(view.processing_state == filt.state.value)
    elif isinstance(filt.state, RecordingState):
        query = query.where(view.recording_state == filt.state.value)
    return query


def list_status(
    session: Session, filt: StatusFilter = NO_FILTER, limit: int | None = 20
) -> list[EpisodeStatus]:
    """The newest episodes matching `filt`, newest first (`limit=None` for all)."""
    view = EPISODE_STATUS.c
    query = _filtered(select(EPISODE_STATUS), filt).order_by(
        view.created_at.desc(), view.episode_id.desc()
    )
    if limit is not None:
        query = query.limit(limit)
    return [
        EpisodeStatus(**{**row._asdict(), "failed_checks": row.failed_checks or 0})
        for row in session.execute(query)
    ]


def status_of(session: Session, episode_ids: Sequence[uuid.UUID]) -> list[EpisodeStatus]:
    """The status rows of the given episodes, by task and index."""
    view = EPISODE_STATUS.c
    query = (
        select(EPISODE_STATUS)
        .where(view.episode_id.in_(list(episode_ids)))
        .order_by(view.task, view.episode_index, view.created_at)
    )
    return [
        EpisodeStatus(**{**row._asdict(), "failed_checks": row.failed_checks or 0})
        for row in session.execute(query)
    ]


def count_status(session: Session, filt: StatusFilter = NO_FILTER) -> int:
    """How many episodes match `filt`. Counted on the table, not the view: the view's joins
    cannot drop rows (all NOT NULL foreign keys) but cost a lookup per row."""
    query = select(func.count()).select_from(EPISODES)
    if filt.task is not None:
        query = query.join(TASKS, TASKS.c.id == EPISODES.c.task_id).where(TASKS.c.name == filt.task)
    if filt.verdict is not None:
        query = query.where(EPISODES.c.verdict == filt.verdict)
    if isinstance(filt.state, ProcessingState):
        query = query.where(EPISODES.c.processing_state == filt.state)
    elif isinstance(filt.state, RecordingState):
        query = query.where(EPISODES.c.recording_state == filt.state)
    return int(session.scalar(query) or 0)


_IN_PROGRESS = frozenset({
    ProcessingState.QUEUED, ProcessingState.CONVERTING, ProcessingState.CONVERTED,
    ProcessingState.VALIDATED,
})  # fmt: skip


def task_summaries(session: Session, task: str | None = None) -> list[TaskSummary]:
    """Per-task counts, the same numbers as the `task_summary` view (a test checks that).

    One GROUP BY over the covering index `ix_episodes_task_summary`, pivoted here, plus a
    per-task max(created_at) from `ix_episodes_task_id_created_at`: several times faster than
    the view's CASE sums at 100,000 episodes (see bench/status_bench.py)."""
    episode, task_ = EPISODES.c, TASKS.c
    newest = (
        select(func.max(episode.created_at))
        .where(episode.task_id == task_.id)
        .correlate(TASKS)
        .scalar_subquery()
    )
    tasks_query = select(task_.id, task_.name, newest).order_by(task_.name)
    groups_query = select(
        episode.task_id,
        episode.verdict,
        episode.recording_state,
        episode.processing_state,
        func.count(),
    ).group_by(episode.task_id, episode.verdict, episode.recording_state, episode.processing_state)
    if task is not None:
        tasks_query = tasks_query.where(task_.name == task)
        groups_query = groups_query.join(TASKS, task_.id == episode.task_id).where(
            task_.name == task
        )
    if session.get_bind().dialect.name == "postgresql":
        # The planner prefers a (parallel) hash aggregate here; streaming the covering index
        # through a plain group aggregate is about 2x faster on 2 cores (measured at 100,000
        # episodes, bench/status_bench.py). SET LOCAL ends with this transaction.
        session.execute(text("SET LOCAL enable_hashagg = off"))
        session.execute(text("SET LOCAL max_parallel_workers_per_gather = 0"))
    counts: dict[int, dict[str, int]] = {}
    groups = cast(Iterable[tuple[int, Verdict, RecordingState, ProcessingState, int]],
                  session.execute(groups_query))  # fmt: skip
    for task_id, verdict, recording, processing, n in groups:
        c = counts.setdefault(task_id, dict.fromkeys(_COUNT_FIELDS, 0))
        c["episodes"] += n
        c[Verdict(verdict).value] += n
        if recording in (RecordingState.INCOMPLETE, RecordingState.DISCARDED):
            c["incomplete_or_discarded"] += n
        processing = ProcessingState(processing)
        if processing is ProcessingState.NONE:
            c["unprocessed"] += n
        elif processing in _IN_PROGRESS:
            c["in_progress"] += n
        else:  # uploaded or failed
            c[processing.value] += n
    return [
        TaskSummary(
            task=name,
            last_recorded_at=last,
            **counts.get(task_id, dict.fromkeys(_COUNT_FIELDS, 0)),
        )
        for task_id, name, last in cast(
            Iterable[tuple[int, str, datetime | None]], session.execute(tasks_query)
        )
    ]


_COUNT_FIELDS = (
    "episodes", "success", "failure", "pending", "incomplete_or_discarded", "unprocessed",
    "in_progress", "uploaded", "failed",
)  # fmt: skip


def task_summaries_from_view(session: Session) -> list[TaskSummary]:
    """The `task_summary` view as people query it by hand (used to cross-check)."""
    summaries = []
    for row in session.execute(select(TASK_SUMMARY).order_by(TASK_SUMMARY.c.task)):
        values = row._asdict()
        # SUM over a task with no episodes is NULL; show it as 0.
        counts = {k: int(values[k] or 0) for k in _COUNT_FIELDS}
        summaries.append(
            TaskSummary(task=values["task"], last_recorded_at=values["last_recorded_at"], **counts)
        )
    return summaries
