"""Episodes: registration, lookup by reference, verdicts, and state changes.

Every state change goes through `raiden_platform.db.states`, and is written as a conditional
UPDATE on the state it was checked against (and, for processing, on the claiming worker), so
two workers can never both move one episode.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from raiden_platform.db import catalog, lookup, states
from raiden_platform.db.episode_models import Episode
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import utcnow
from raiden_platform.errors import ConcurrentUpdateError


@dataclass(frozen=True, slots=True)
class NewEpisode:
    """What the recorder knows about an episode when it registers it."""

    task: str
    teacher: str
    rig: str
    episode_index: int
    raw_path: str
    id: uuid.UUID = field(default_factory=uuid.uuid4)
    recording_state: RecordingState = RecordingState.RECORDED
    verdict: Verdict = Verdict.PENDING
    started_at: datetime | None = None
    ended_at: datetime | None = None
    robot_frame_count: int | None = None
    robot_hz: float | None = None
    cameras: tuple[str, ...] = ()
    camera_config: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None


def register_episode(session: Session, new: NewEpisode) -> Episode:
    """Insert one episode row; the task and teacher must exist, the rig is created on demand."""
    task = catalog.get_task(session, new.task)
    teacher = catalog.get_teacher(session, new.teacher)
    rig = catalog.ensure_rig(session, new.rig)
    duration = None
    if new.started_at is not None and new.ended_at is not None:
        duration = (new.ended_at - new.started_at).total_seconds()
    episode = Episode(
        id=new.id,
        task=task,
        teacher=teacher,
        rig=rig,
        episode_index=new.episode_index,
        raw_path=new.raw_path,
        recording_state=new.recording_state,
        verdict=new.verdict,
        started_at=new.started_at,
        ended_at=new.ended_at,
        duration_s=duration,
        robot_frame_count=new.robot_frame_count,
        robot_hz=new.robot_hz,
        cameras=list(new.cameras),
        camera_config_id=(
            catalog.snapshot_camera_config(session, new.camera_config).id
            if new.camera_config is not None
            else None
        ),
        calibration_id=(
            catalog.snapshot_calibration(session, new.calibration).id
            if new.calibration is not None
            else None
        ),
    )
    session.add(episode)
    session.flush()
    return episode


def resolve_episode(session: Session, ref: str) -> Episode:
    """The episode a person names (`raiden_platform.episode_ref`): by UUID, by a unique UUID
    prefix, or by `task/index` (the newest episode with that index); see `db.lookup`."""
    return get_episode(session, lookup.resolve(session, ref).id)


def get_episode(session: Session, episode_id: uuid.UUID, *, refresh: bool = False) -> Episode:
    """The episode with this id, or NotFoundError. `refresh` reloads its columns from the
    database even when the session holds it already (for checks of a state that another
    session may have changed since)."""
    episode = session.get(Episode, episode_id, populate_existing=refresh)
    if episode is None:
        raise lookup.unknown_id(episode_id)
    return episode


def set_verdict(session: Session, episode_id: uuid.UUID, verdict: Verdict) -> Episode:
    episode = get_episode(session, episode_id)
    states.check_verdict(episode.recording_state, str(episode_id))
    episode.verdict = verdict
    session.flush()
    return episode


def set_recording_state(
    session: Session, episode_id: uuid.UUID, requested: RecordingState
) -> Episode:
    episode = get_episode(session, episode_id)
    states.check_recording(episode.recording_state, requested, str(episode_id))
    _compare_and_set(
        session,
        episode,
        Episode.recording_state,
        episode.recording_state,
        {"recording_state": requested},
    )
    return episode


def set_processing_state(
    session: Session,
    episode_id: uuid.UUID,
    requested: ProcessingState,
    *,
    error: str | None = None,
    worker: str | None = None,
    **columns: Any,
) -> Episode:
    """Move an episode's processing state, checked by the state machine. `error` is stored
    with `failed` and cleared otherwise; other keyword arguments set episode columns. With
    `worker`, the change only happens while that worker still holds the claim: a worker whose
    stale claim was taken over gets ConcurrentUpdateError instead of overwriting."""
    episode = get_episode(session, episode_id)
    states.check_processing(episode.processing_state, requested, str(episode_id))
    values: dict[str, Any] = {"processing_state": requested, "processing_error": error, **columns}
    claim = (Episode.claimed_by == worker,) if worker is not None else ()
    _compare_and_set(session, episode, Episode.processing_state, episode.processing_state,
                     values, claim)  # fmt: skip
    return episode


def _compare_and_set(
    session: Session,
    episode: Episode,
    column: Any,
    expected: Any,
    values: dict[str, Any],
    conditions: tuple[Any, ...] = (),
) -> None:
    values.setdefault("updated_at", utcnow())
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode.id, column == expected, *conditions)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        raise ConcurrentUpdateError(f"episode {episode.id} changed concurrently; retry")
    session.refresh(episode)
