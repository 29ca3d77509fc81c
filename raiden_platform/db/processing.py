"""The database side of processing an episode: claiming one episode, the claim's heartbeat,
`processing_runs` rows per stage, stored validation checks, and the processed files and object
keys in `episode_files`. The flows only orchestrate; what they record is decided here.

State changes still go through `episodes.set_processing_state` (the state machine); this module
adds the claim of one given episode (the event-triggered flow) next to the batch claim in
`claims`, with the same readiness rule and the same compare-and-set guarantees.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any

from sqlalchemy import and_, delete, or_, select, update
from sqlalchemy.orm import Session

from raiden_platform.db import states
from raiden_platform.db.claims import ready_for_processing
from raiden_platform.db.models import Episode, EpisodeFile, ProcessingRun, Task, ValidationCheck
from raiden_platform.db.states import FileKind, ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import utcnow
from raiden_platform.errors import NotFoundError


class Stage(StrEnum):
    """The stages of `process-episode`, as named in `processing_runs.stage`."""

    CONVERT = "convert"
    ALIGN = "align"
    VALIDATE = "validate"
    UPLOAD = "upload"


class RunOutcome(StrEnum):
    RUNNING = "running"
    COMPLETED = "completed"
    SKIPPED = "skipped"  # nothing to do (output already up to date, objects already stored)
    FAILED = "failed"
    ABANDONED = "abandoned"  # its worker died; another worker took the episode over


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


@dataclass(frozen=True, slots=True)
class CheckRecord:
    name: str
    passed: bool
    severity: str
    measured_value: float | None
    threshold: float | None
    message: str


@dataclass(frozen=True, slots=True)
class FileRecord:
    relative_path: str
    size_bytes: int
    sha256: str


def _work(episode: Episode) -> EpisodeWork:
    return EpisodeWork(episode.id, episode.task.name, episode.episode_index, episode.rig.name,
                       episode.raw_path, episode.processing_state, episode.claimed_by,
                       episode.attempt_count)  # fmt: skip


def _get(session: Session, episode_id: uuid.UUID) -> Episode:
    episode = session.get(Episode, episode_id, populate_existing=True)
    if episode is None:
        raise NotFoundError("episode", str(episode_id), "see `raiden status`")
    return episode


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
    ProcessingState.NONE, ProcessingState.UPLOADED, ProcessingState.FAILED,
    *states.STALE_CLAIMABLE,
}  # fmt: skip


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
    ready = (_reprocessable(now, stale_after_s) if force
             else ready_for_processing(now, stale_after_s, converter_version))  # fmt: skip
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode_id, ready)
        .values(processing_state=ProcessingState.QUEUED, claimed_by=worker, claimed_at=now,
                attempt_count=Episode.attempt_count + 1, processing_error=None, updated_at=now)
        .execution_options(synchronize_session=False)
    )  # fmt: skip
    episode = _get(session, episode_id)
    if result.rowcount != 1:  # type: ignore[attr-defined]
        return ClaimOutcome(None, why_not_ready(episode, converter_version))
    abandon_runs(session, episode_id, f"taken over by {worker}")
    return ClaimOutcome(_work(episode), "claimed")


def adopt_claim(session: Session, episode_id: uuid.UUID, worker: str) -> ClaimOutcome:
    """Take up an episode that `claims.claim_episodes` queued for `worker` (the sweep claims a
    batch, then processes each)."""
    episode = _get(session, episode_id)
    if episode.claimed_by != worker or episode.processing_state is not ProcessingState.QUEUED:
        return ClaimOutcome(None, f"the claim of {worker} is gone ({episode.claimed_by} holds "
                                  f"it, {episode.processing_state.value})")  # fmt: skip
    abandon_runs(session, episode_id, f"taken over by {worker}")
    return ClaimOutcome(_work(episode), "claimed")


def touch_claim(session: Session, episode_id: uuid.UUID, worker: str,
                now: datetime | None = None) -> bool:  # fmt: skip
    """The claim's heartbeat: refresh `claimed_at` while `worker` still holds it."""
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode_id, Episode.claimed_by == worker)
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


# --- processing_runs ---------------------------------------------------------------------


def start_run(
    session: Session,
    episode_id: uuid.UUID,
    stage: Stage,
    *,
    flow_run_id: str | None,
    converter_version: str | None,
    parameters: dict[str, Any] | None = None,
) -> int:
    run = ProcessingRun(episode_id=episode_id, stage=stage.value, flow_run_id=flow_run_id,
                        converter_version=converter_version, parameters=parameters or {},
                        outcome=RunOutcome.RUNNING.value)  # fmt: skip
    session.add(run)
    session.flush()
    return run.id


def finish_run(
    session: Session,
    run_id: int,
    outcome: RunOutcome,
    *,
    error: str | None = None,
    parameters: dict[str, Any] | None = None,
) -> None:
    """Close a run. `parameters` are merged into the ones it started with."""
    run = session.get(ProcessingRun, run_id)
    if run is None:
        raise NotFoundError("processing run", str(run_id))
    run.outcome = outcome.value
    run.error = error
    run.finished_at = utcnow()
    if parameters:
        run.parameters = {**run.parameters, **parameters}
    session.flush()


def abandon_runs(session: Session, episode_id: uuid.UUID, reason: str) -> int:
    """Close every run of the episode still marked running (its worker is gone)."""
    result = session.execute(
        update(ProcessingRun)
        .where(ProcessingRun.episode_id == episode_id,
               ProcessingRun.outcome == RunOutcome.RUNNING.value)
        .values(outcome=RunOutcome.ABANDONED.value, error=reason, finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )  # fmt: skip
    return int(result.rowcount)  # type: ignore[attr-defined]


def runs_of(session: Session, episode_id: uuid.UUID) -> list[ProcessingRun]:
    return list(session.scalars(select(ProcessingRun).where(ProcessingRun.episode_id == episode_id)
                                .order_by(ProcessingRun.id)))  # fmt: skip


# --- validation checks -------------------------------------------------------------------


def store_checks(session: Session, episode_id: uuid.UUID, run_id: int,
                 checks: Iterable[CheckRecord]) -> int:  # fmt: skip
    """Store one validation run's checks (replacing any stored for that run: a retried task
    writes them once)."""
    session.execute(delete(ValidationCheck).where(ValidationCheck.processing_run_id == run_id))
    rows = [ValidationCheck(episode_id=episode_id, processing_run_id=run_id, name=c.name,
                            passed=c.passed, severity=c.severity, measured_value=c.measured_value,
                            threshold=c.threshold, message=c.message) for c in checks]  # fmt: skip
    session.add_all(rows)
    session.flush()
    return len(rows)


def checks_of_run(session: Session, run_id: int) -> list[ValidationCheck]:
    return list(session.scalars(select(ValidationCheck)
                                .where(ValidationCheck.processing_run_id == run_id)
                                .order_by(ValidationCheck.id)))  # fmt: skip


# --- episode_files -------------------------------------------------------------------------


def files_of(session: Session, episode_id: uuid.UUID, kind: FileKind) -> list[EpisodeFile]:
    return list(session.scalars(select(EpisodeFile)
                                .where(EpisodeFile.episode_id == episode_id,
                                       EpisodeFile.kind == kind)
                                .order_by(EpisodeFile.relative_path)))  # fmt: skip


def record_files(session: Session, episode_id: uuid.UUID, kind: FileKind,
                 files: Sequence[FileRecord]) -> None:  # fmt: skip
    """Make the episode's `kind` rows exactly `files`: new ones added, changed ones updated
    (their upload forgotten), vanished ones removed; unchanged ones keep their S3 key."""
    existing = {row.relative_path: row for row in files_of(session, episode_id, kind)}
    wanted = {f.relative_path: f for f in files}
    for path, row in existing.items():
        if path not in wanted:
            session.delete(row)
    for path, record in wanted.items():
        found = existing.get(path)
        if found is None:
            session.add(EpisodeFile(episode_id=episode_id, kind=kind, relative_path=path,
                                    bytes=record.size_bytes, sha256=record.sha256))  # fmt: skip
        elif found.sha256 != record.sha256 or found.bytes != record.size_bytes:
            found.sha256, found.bytes = record.sha256, record.size_bytes
            found.s3_key, found.uploaded_at = None, None
    session.flush()


def record_uploads(session: Session, episode_id: uuid.UUID, kind: FileKind,
                   keys: dict[str, str], when: datetime | None = None) -> int:  # fmt: skip
    """Store the object key of each uploaded file (relative path -> key). Returns how many
    rows were updated; a path the episode has no row for is a bug in the caller."""
    when = when or utcnow()
    rows = {row.relative_path: row for row in files_of(session, episode_id, kind)}
    unknown = sorted(set(keys) - set(rows))
    if unknown:
        raise ValueError(f"episode {episode_id} has no {kind.value} file {unknown[0]!r}")
    for path, key in keys.items():
        rows[path].s3_key, rows[path].uploaded_at = key, when
    session.flush()
    return len(keys)


# --- finding work --------------------------------------------------------------------------


def sweep_candidates(session: Session, *, stale_after_s: float, converter_version: str,
                     limit: int | None = None, now: datetime | None = None
                     ) -> list[uuid.UUID]:  # fmt: skip
    """Episodes a sweep would claim now, oldest first (read only)."""
    ready = ready_for_processing(now or utcnow(), stale_after_s, converter_version)
    query = select(Episode.id).where(ready).order_by(Episode.created_at, Episode.id)
    return list(session.scalars(query.limit(limit) if limit else query))


def reprocess_candidates(session: Session, *, task: str | None = None,
                         since: datetime | None = None, stale_after_s: float,
                         now: datetime | None = None) -> list[uuid.UUID]:  # fmt: skip
    """Episodes `reprocess` would take: of `task` (all tasks when None), started at or after
    `since`, recorded and successful, not held by a live worker; oldest first."""
    query = select(Episode.id).where(_reprocessable(now or utcnow(), stale_after_s))
    if task is not None:
        query = query.join(Task, Task.id == Episode.task_id).where(Task.name == task)
    if since is not None:
        query = query.where(Episode.started_at >= since)
    return list(session.scalars(query.order_by(Episode.created_at, Episode.id)))
