"""The mapped classes of the tables every command reads (`db/tables.py`): `Base`, the
catalog (rigs, teachers, tasks, camera and calibration snapshots), episodes and their review
history. `raiden_platform.db.models` holds these and the rest (files, processing runs,
checks, dataset releases) and is what code imports; the modules `raiden label` runs on
(catalog, episodes, reviews) import this one; `raiden status` needs none of it.

The columns are defined once, in `db/tables.py`; the annotations here only type them (a test
checks they name every column and nothing else). `Base.metadata` holds every table once
`raiden_platform.db.models` is imported."""

import uuid
from datetime import datetime
from typing import Any

from sqlalchemy.orm import DeclarativeBase, Mapped, relationship

from raiden_platform.db import tables
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.tables import LIVE_EPISODE_INDEX, NAMING_CONVENTION, str_enum
from raiden_platform.db.types import UtcDateTime, UuidString

__all__ = [
    "LIVE_EPISODE_INDEX", "NAMING_CONVENTION", "Base", "Calibration", "CameraConfig", "Episode",
    "EpisodeReview", "Rig", "Task", "Teacher", "str_enum",
]  # fmt: skip


class Base(DeclarativeBase):
    metadata = tables.METADATA
    type_annotation_map = {datetime: UtcDateTime(), uuid.UUID: UuidString()}


class Rig(Base):
    __table__ = tables.RIGS

    id: Mapped[int]
    name: Mapped[str]
    created_at: Mapped[datetime]


class Teacher(Base):
    __table__ = tables.TEACHERS

    id: Mapped[int]
    name: Mapped[str]
    created_at: Mapped[datetime]


class Task(Base):
    __table__ = tables.TASKS

    id: Mapped[int]
    name: Mapped[str]
    instruction: Mapped[str]
    created_at: Mapped[datetime]


class _Snapshot:
    """The columns of a content-addressed JSON snapshot table (`tables._snapshot`)."""

    id: Mapped[int]
    sha256: Mapped[str]
    data: Mapped[dict[str, Any]]
    created_at: Mapped[datetime]


class CameraConfig(_Snapshot, Base):
    """A snapshot of a rig's camera configuration, deduplicated by content hash."""

    __table__ = tables.CAMERA_CONFIGS


class Calibration(_Snapshot, Base):
    """A snapshot of a calibration result, deduplicated by content hash."""

    __table__ = tables.CALIBRATIONS


class Episode(Base):
    """One demonstration. Its identity is the UUID, never its path."""

    __table__ = tables.EPISODES

    id: Mapped[uuid.UUID]
    task_id: Mapped[int]
    teacher_id: Mapped[int]
    rig_id: Mapped[int]
    camera_config_id: Mapped[int | None]
    calibration_id: Mapped[int | None]
    episode_index: Mapped[int]
    raw_path: Mapped[str]
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    duration_s: Mapped[float | None]
    robot_frame_count: Mapped[int | None]
    robot_hz: Mapped[float | None]
    cameras: Mapped[list[str]]
    recording_state: Mapped[RecordingState]
    verdict: Mapped[Verdict]
    processing_state: Mapped[ProcessingState]
    processing_error: Mapped[str | None]
    attempt_count: Mapped[int]
    claimed_by: Mapped[str | None]
    claimed_at: Mapped[datetime | None]
    converter_version: Mapped[str | None]
    processed_path: Mapped[str | None]
    processed_frame_count: Mapped[int | None]
    s3_uri: Mapped[str | None]
    created_at: Mapped[datetime]
    updated_at: Mapped[datetime]
    excluded: Mapped[bool]
    keep_ranges: Mapped[list[list[int]] | None]
    review_revision: Mapped[int]

    task: Mapped[Task] = relationship(lazy="joined", innerjoin=True)
    teacher: Mapped[Teacher] = relationship(lazy="joined", innerjoin=True)
    rig: Mapped[Rig] = relationship(lazy="joined", innerjoin=True)


class EpisodeReview(Base):
    """One change of one review field of an episode (verdict, note, excluded, keep_ranges):
    who, when, the old and the new value as text. Written only by `db.reviews`."""

    __table__ = tables.EPISODE_REVIEWS

    id: Mapped[int]
    episode_id: Mapped[uuid.UUID]
    revision: Mapped[int]
    field: Mapped[str]
    old_value: Mapped[str | None]
    new_value: Mapped[str | None]
    reviewer: Mapped[str]
    created_at: Mapped[datetime]
