"""The database side of processing one episode: claiming a given episode, the claim's
heartbeat, giving a claim back, and finding the episodes a sweep or a reprocess would take.
The stage runs and checks are in `runs`, the files and object keys in `files`; the flows only
orchestrate, what they record is decided in these modules.

State changes still go through `episodes.set_processing_state` (the state machine); this module
adds the claim of one given episode (the event-triggered flow) next to the batch claim in
`claims`, with the same readiness rule and the same compare-and-set guarantees.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import and_, or_, select, update
from sqlalchemy.orm import Session

from raiden_platform.db import states
from raiden_platform.db.claims import claim_values, ready_for_processing
from raiden_platform.db.episodes import get_episode
from raiden_platform.db.models import Episode, ProcessingRun, Task
from raiden_platform.db.runs import abandon_runs
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import utcnow


@dataclass(frozen=True, slots=True)
class EpisodeWork:
    """What a worker needs to know about an episode it holds."""

    episode_id: uuid.UUID
    task: str
    index: int
    rig: str
    raw_path: str
    state: ProcessingState
    claimed_by: str | None
    attempt: int

    @property
    def label(self) -> str:
        return f"{self.task}/{self.index:04d}"


@dataclass(frozen=True, slots=True)
class ClaimOutcome:
    work: EpisodeWork | None  # None: not claimed, `reason` says why
    reason: str
    label: str = ""  # task/NNNN of the episode


def _work(episode: Episode) -> EpisodeWork:
    return EpisodeWork(
        episode.id,
        episode.task.name,
        episode.episode_index,
        episode.rig.name,
        episode.raw_path,
        episode.processing_state,
        episode.claimed_by,
        episode.attempt_count,
    )


def _label(episode: Episode) -> str:
    return f"{episode.task.name}/{episode.episode_index:04d}"


def _reprocessable(now: datetime, stale_after_s: float) -> Any:
    """What `force` may claim: anything recorded and successful that no live worker holds."""
    cutoff = now - timedelta(seconds=stale_after_s)
    return and_(
        Episode.recording_state == RecordingState.RECORDED,
        Episode.verdict == Verdict.SUCCESS,
        or_(
            Episode.processing_state.in_(
                (ProcessingState.NONE, ProcessingState.UPLOADED, ProcessingState.FAILED)
            ),
            and_(
                Episode.processing_state.in_(states.STALE_CLAIMABLE),
                or_(Episode.claimed_by.is_(None), Episode.claimed_at < cutoff),
            ),
        ),
    )


# A claim may only pick episodes that the state machine allows to become `queued`.
assert states.processing_sources(ProcessingState.QUEUED) >= {
    ProcessingState.NONE,
    ProcessingState.UPLOADED,
    ProcessingState.FAILED,
    *states.STALE_CLAIMABLE,
}


def why_not_ready(episode: Episode, converter_version: str) -> str:
    """A person's explanation of why an episode was not claimed."""
    if episode.recording_state is not RecordingState.RECORDED:
        return f"its recording is {episode.recording_state.value}, not recorded"
    if episode.verdict is not Verdict.SUCCESS:
        return f"its verdict is {episode.verdict.value}, not success"
    state = episode.processing_state
    if state is ProcessingState.UPLOADED and episode.converter_version == converter_version:
        return f"it is already uploaded (converter {converter_version})"
    if state is ProcessingState.FAILED:
        return f"it failed ({episode.processing_error or 'no reason given'}); use --reconvert"
    if episode.claimed_by is not None:
        return f"{episode.claimed_by} is processing it ({state.value})"
    return f"it is {state.value}"


def claim_episode(
    session: Session,
    episode_id: uuid.UUID,
    worker: str,
    *,
    stale_after_s: float,
    converter_version: str,
    force: bool = False,
    now: datetime | None = None,
) -> ClaimOutcome:
    """Claim one given episode for `worker` if it is ready (the rule of
    `claims.ready_for_processing`; with `force`, also one already uploaded or failed). One
    conditional UPDATE: of two workers racing for it, exactly one gets it. Runs left open by
    a previous, dead holder are closed as abandoned. Commit to publish the claim."""
    now = now or utcnow()
    ready = (
        _reprocessable(now, stale_after_s)
        if force
        else ready_for_processing(now, stale_after_s, converter_version)
    )
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode_id, ready)
        .values(claim_values(worker, now))
        .execution_options(synchronize_session=False)
    )
    episode = get_episode(session, episode_id, refresh=True)
    if result.rowcount != 1:  # type: ignore[attr-defined]
        return ClaimOutcome(None, why_not_ready(episode, converter_version), _label(episode))
    abandon_runs(session, episode_id, f"taken over by {worker}")
    return ClaimOutcome(_work(episode), "claimed", _label(episode))


def not_ready(
    session: Session,
    episode_ids: list[uuid.UUID],
    *,
    stale_after_s: float,
    converter_version: str,
    force: bool = False,
) -> dict[uuid.UUID, str]:
    """Of the given episodes, those a claim would not take now (the rule of `claim_episode`),
    each with the reason: what `raiden process` can say without starting any flow."""
    now = utcnow()
    ready = (
        _reprocessable(now, stale_after_s)
        if force
        else ready_for_processing(now, stale_after_s, converter_version)
    )
    taken = set(session.scalars(select(Episode.id).where(Episode.id.in_(episode_ids), ready)))
    return {
        episode_id: why_not_ready(get_episode(session, episode_id, refresh=True), converter_version)
        for episode_id in episode_ids
        if episode_id not in taken
    }


def any_ready(session: Session, *, stale_after_s: float, converter_version: str) -> bool:
    """Whether a sweep would find anything to claim now."""
    ready = ready_for_processing(utcnow(), stale_after_s, converter_version)
    return session.scalar(select(Episode.id).where(ready).limit(1)) is not None


def adopt_claim(session: Session, episode_id: uuid.UUID, worker: str) -> ClaimOutcome:
    """Take up an episode that `claims.claim_episodes` queued for `worker` (the sweep claims a
    batch, then processes each)."""
    episode = get_episode(session, episode_id, refresh=True)
    if episode.claimed_by != worker or episode.processing_state is not ProcessingState.QUEUED:
        return ClaimOutcome(
            None,
            f"the claim of {worker} is gone ({episode.claimed_by} holds "
            f"it, {episode.processing_state.value})",
            _label(episode),
        )
    abandon_runs(session, episode_id, f"taken over by {worker}")
    return ClaimOutcome(_work(episode), "claimed", _label(episode))


def touch_claim(
    session: Session,
    episode_id: uuid.UUID | None,
    worker: str,
    now: datetime | None = None,
) -> bool:
    """The claim's heartbeat: refresh `claimed_at` while `worker` still holds the episode (or,
    with `episode_id` None, every episode it holds). False if it holds none."""
    condition = [Episode.claimed_by == worker]
    if episode_id is not None:
        condition.append(Episode.id == episode_id)
    result = session.execute(
        update(Episode)
        .where(*condition)
        .values(claimed_at=now or utcnow())
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


def release_in_flight(session: Session, episode_id: uuid.UUID, worker: str, error: str) -> bool:
    """Give up a claim without failing the episode (an upload that could not reach the store):
    the state stays as it is, the reason is kept, and the next sweep claims it again."""
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode_id, Episode.claimed_by == worker)
        .values(claimed_by=None, claimed_at=None, processing_error=error, updated_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


# --- finding work ------------------------------------------------------------------------


def sweep_candidates(
    session: Session,
    *,
    stale_after_s: float,
    converter_version: str,
    limit: int | None = None,
    now: datetime | None = None,
) -> list[uuid.UUID]:
    """Episodes a sweep would claim now, oldest first (read only)."""
    ready = ready_for_processing(now or utcnow(), stale_after_s, converter_version)
    query = select(Episode.id).where(ready).order_by(Episode.created_at, Episode.id)
    return list(session.scalars(query.limit(limit) if limit else query))


def reprocess_candidates(
    session: Session,
    *,
    task: str | None = None,
    since: datetime | None = None,
    stale_after_s: float,
    now: datetime | None = None,
) -> list[uuid.UUID]:
    """Episodes `reprocess` would take: of `task` (all tasks when None), started at or after
    `since`, recorded and successful, not held by a live worker; oldest first."""
    query = select(Episode.id).where(_reprocessable(now or utcnow(), stale_after_s))
    if task is not None:
        query = query.join(Task, Task.id == Episode.task_id).where(Task.name == task)
    if since is not None:
        query = query.where(Episode.started_at >= since)
    return list(session.scalars(query.order_by(Episode.created_at, Episode.id)))


def episodes_run_since(session: Session, since: datetime) -> list[uuid.UUID]:
    """Episodes with a processing run started at or after `since`."""
    query = select(ProcessingRun.episode_id).where(ProcessingRun.started_at >= since)
    return list(session.scalars(query.distinct()))
