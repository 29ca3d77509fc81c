"""The database steps of `process-episode` as Prefect tasks: each is one transaction through
`raiden_platform.db.processing`, retried with backoff when the database is briefly away
(options from the settings, applied with `with_options` by the flow)."""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

from prefect import task
from prefect.utilities.annotations import quote
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import files, processing, runs
from raiden_platform.db.claims import claim_episodes
from raiden_platform.db.engine import session_scope
from raiden_platform.db.episodes import set_processing_state
from raiden_platform.db.files import FileRecord
from raiden_platform.db.models import Episode
from raiden_platform.db.processing import ClaimOutcome, EpisodeWork
from raiden_platform.db.runs import CheckRecord, RunOutcome, Stage
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.db.types import utcnow
from raiden_platform.errors import ConcurrentUpdateError

Sessions = sessionmaker[Session]
T = TypeVar("T")


def opaque(value: T) -> T:
    """`value` as a task argument Prefect passes through without walking it (it looks into
    every element of a task's arguments for upstream futures: ~0.1 s for an episode's 5,000
    file records, per call)."""
    return cast(T, quote(value))


@dataclass(frozen=True)
class StageEnd:
    """Everything a stage writes when it ends, in one transaction. The state change comes
    first and is conditional on the claim, so a worker that lost it writes nothing."""

    run_id: int
    outcome: RunOutcome
    error: str | None = None
    state: ProcessingState | None = None
    columns: dict[str, Any] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    files: dict[FileKind, list[FileRecord]] = field(default_factory=dict)
    uploads: dict[FileKind, dict[str, str]] = field(default_factory=dict)
    checks: list[CheckRecord] = field(default_factory=list)


@task(name="claim", task_run_name="claim-{label}", persist_result=False)
def claim(
    sessions: Sessions,
    episode_id: uuid.UUID,
    worker: str,
    *,
    adopt: bool,
    stale_after_s: float,
    converter_version: str,
    force: bool,
    label: str,
) -> ClaimOutcome:
    with session_scope(sessions) as session:
        if adopt:
            return processing.adopt_claim(session, episode_id, worker)
        return processing.claim_episode(
            session,
            episode_id,
            worker,
            stale_after_s=stale_after_s,
            converter_version=converter_version,
            force=force,
        )


@task(name="claim-next", persist_result=False)
def claim_next(
    sessions: Sessions, worker: str, *, stale_after_s: float, converter_version: str
) -> uuid.UUID | None:
    """The sweep's claim: the oldest ready episode nobody else holds (SKIP LOCKED)."""
    with session_scope(sessions) as session:
        picked = claim_episodes(
            session, worker, 1, stale_after_s=stale_after_s, converter_version=converter_version
        )
    return picked[0] if picked else None


@task(name="find-episodes", persist_result=False)
def find_reprocess(
    sessions: Sessions, *, task_name: str | None, since: Any, stale_after_s: float
) -> list[uuid.UUID]:
    with session_scope(sessions) as session:
        return processing.reprocess_candidates(
            session, task=task_name, since=since, stale_after_s=stale_after_s
        )


@task(name="label", persist_result=False)
def episode_label(sessions: Sessions, episode_id: uuid.UUID) -> str:
    """`task/NNNN` of an episode, for names; the UUID prefix if it is unknown."""
    with session_scope(sessions) as session:
        episode = session.scalar(select(Episode).where(Episode.id == episode_id))
        if episode is None:
            return str(episode_id)[:8]
        return f"{episode.task.name}/{episode.episode_index:04d}"


@task(name="begin-stage", task_run_name="{stage}-begin-{label}", persist_result=False)
def begin_stage(
    sessions: Sessions,
    work: EpisodeWork,
    worker: str,
    stage: Stage,
    *,
    state: ProcessingState | None,
    flow_run_id: str | None,
    converter_version: str,
    parameters: dict[str, Any],
    label: str,
) -> int:
    """Move to `state` (if any; else only check the claim) and open the stage's run row."""
    with session_scope(sessions) as session:
        if state is not None:
            set_processing_state(
                session, work.episode_id, state, worker=worker, claimed_at=utcnow()
            )
        elif not processing.touch_claim(session, work.episode_id, worker):
            raise ConcurrentUpdateError(f"episode {work.episode_id}: {worker} lost its claim")
        return runs.start_run(
            session,
            work.episode_id,
            stage,
            flow_run_id=flow_run_id,
            converter_version=converter_version,
            parameters=parameters,
        )


@task(name="end-stage", task_run_name="{stage}-end-{label}", persist_result=False)
def end_stage(
    sessions: Sessions, work: EpisodeWork, worker: str, stage: Stage, end: StageEnd, *, label: str
) -> None:
    with session_scope(sessions) as session:
        if end.state is not None:
            set_processing_state(
                session,
                work.episode_id,
                end.state,
                worker=worker,
                **{"claimed_at": utcnow(), **end.columns},
            )
        elif not processing.touch_claim(session, work.episode_id, worker):
            raise ConcurrentUpdateError(f"episode {work.episode_id}: {worker} lost its claim")
        for kind, records in end.files.items():
            files.record_files(session, work.episode_id, kind, records)
        for kind, keys in end.uploads.items():
            files.record_uploads(session, work.episode_id, kind, keys)
        if end.checks:
            runs.store_checks(session, work.episode_id, end.run_id, end.checks)
        runs.finish_run(
            session, end.run_id, end.outcome, error=end.error, parameters=end.parameters
        )


@task(name="mark-failed", task_run_name="mark-failed-{label}", persist_result=False)
def mark_failed(
    sessions: Sessions,
    work: EpisodeWork,
    worker: str,
    run_id: int | None,
    error: str,
    *,
    converter_version: str,
    label: str,
) -> None:
    """The episode cannot be processed as it is (bad input, failed blocking checks)."""
    with session_scope(sessions) as session:
        set_processing_state(
            session,
            work.episode_id,
            ProcessingState.FAILED,
            error=error,
            worker=worker,
            claimed_by=None,
            claimed_at=None,
            converter_version=converter_version,
        )
        if run_id is not None:
            runs.finish_run(session, run_id, RunOutcome.FAILED, error=error)


@task(name="release", task_run_name="release-{label}", persist_result=False)
def release(
    sessions: Sessions,
    work: EpisodeWork,
    worker: str,
    run_id: int | None,
    error: str,
    *,
    label: str,
) -> None:
    """Give the episode back in its current state, to be retried by a later sweep."""
    with session_scope(sessions) as session:
        if run_id is not None:
            runs.finish_run(session, run_id, RunOutcome.FAILED, error=error)
        processing.release_in_flight(session, work.episode_id, worker, error)


@task(name="close-run", task_run_name="close-run-{label}", persist_result=False)
def close_run(
    sessions: Sessions, run_id: int, outcome: RunOutcome, error: str, *, label: str
) -> None:
    """Close a run without touching the episode (the claim went to another worker)."""
    with session_scope(sessions) as session:
        runs.finish_run(session, run_id, outcome, error=error)
