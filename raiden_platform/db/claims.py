"""Claiming work: hand each ready episode to exactly one worker, even under concurrency.

PostgreSQL: `SELECT ... FOR UPDATE SKIP LOCKED LIMIT n`, then an UPDATE of those rows, so
concurrent claimers skip each other's rows instead of waiting. SQLite: the same two
statements, serialised by the database's write lock (WAL mode, busy timeout, BEGIN IMMEDIATE).
"""

from __future__ import annotations

import uuid
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, and_, or_, select, update
from sqlalchemy.orm import Session

from raiden_platform.db import states
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import utcnow

FRESH = frozenset({ProcessingState.NONE})
OUTDATED = frozenset({ProcessingState.UPLOADED})

# The claim query may only pick episodes that the state machine allows to become `queued`.
assert states.processing_sources(ProcessingState.QUEUED) >= (
    FRESH | OUTDATED | states.STALE_CLAIMABLE
)


def ready_for_processing(
    now: datetime, stale_after_s: float, converter_version: str | None = None
) -> ColumnElement[bool]:
    """Recorded, successful episodes that nobody is working on: never processed, claimed by a
    worker that went quiet for `stale_after_s` or that gave its claim back part-way (an upload
    that could not reach the store), or (given `converter_version`) processed by another
    converter version."""
    cutoff = now - timedelta(seconds=stale_after_s)
    candidates = [
        Episode.processing_state.in_(FRESH),
        and_(
            Episode.processing_state.in_(states.STALE_CLAIMABLE),
            or_(Episode.claimed_at < cutoff, Episode.claimed_by.is_(None)),
        ),
    ]
    if converter_version is not None:
        candidates.append(
            and_(
                Episode.processing_state.in_(OUTDATED),
                or_(
                    Episode.converter_version.is_(None),
                    Episode.converter_version != converter_version,
                ),
            )
        )
    return and_(
        Episode.recording_state == RecordingState.RECORDED,
        Episode.verdict == Verdict.SUCCESS,
        or_(*candidates),
    )


def claim_values(worker: str, now: datetime) -> dict[str, Any]:
    """The columns a claim sets: queued, held by `worker` since `now`, one more attempt."""
    return {
        "processing_state": ProcessingState.QUEUED,
        "claimed_by": worker,
        "claimed_at": now,
        "attempt_count": Episode.attempt_count + 1,
        "processing_error": None,
        "updated_at": now,
    }


def claim_episodes(
    session: Session,
    worker: str,
    limit: int,
    *,
    stale_after_s: float,
    converter_version: str | None = None,
    now: datetime | None = None,
) -> list[uuid.UUID]:
    """Atomically claim up to `limit` ready episodes for `worker`, oldest first; they move to
    `queued` with `claimed_by`/`claimed_at` set and one more attempt counted. Commit the
    session to publish the claim."""
    if limit <= 0:
        return []
    now = now or utcnow()
    ready = ready_for_processing(now, stale_after_s, converter_version)
    # Two statements in one transaction. The row locks taken by the SELECT (PostgreSQL) or
    # the write lock taken at BEGIN IMMEDIATE (SQLite) keep other claimers off these rows
    # until commit. A single UPDATE ... WHERE id IN (SELECT ... LIMIT n) is not safe on
    # PostgreSQL: the planner may evaluate the subquery more than once and exceed the limit.
    picked = list(
        session.scalars(
            select(Episode.id)
            .where(ready)
            .order_by(Episode.created_at, Episode.id)
            .limit(limit)
            .with_for_update(skip_locked=True)
        )
    )
    if not picked:
        return []
    session.execute(
        update(Episode)
        .where(Episode.id.in_(picked))
        .values(claim_values(worker, now))
        .execution_options(synchronize_session=False)
    )
    return picked


def release_claim(session: Session, episode_id: uuid.UUID, worker: str) -> bool:
    """Give back a claim that has not started (queued -> none). False if not ours any more."""
    result = session.execute(
        update(Episode)
        .where(
            Episode.id == episode_id,
            Episode.claimed_by == worker,
            Episode.processing_state == ProcessingState.QUEUED,
        )
        .values(
            processing_state=ProcessingState.NONE,
            claimed_by=None,
            claimed_at=None,
            updated_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]
