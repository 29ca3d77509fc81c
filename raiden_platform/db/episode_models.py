"""The models every command reads: `Base`, the catalog (rigs, teachers, tasks, camera and
calibration snapshots), episodes and their review history. `raiden_platform.db.models` holds
these and the rest (files, processing runs, checks, dataset releases) and is what code
imports; the modules `raiden status` and `raiden label` run on (catalog, episodes, reviews,
status) import this one, which maps half the columns in half the time.

`Base.metadata` holds every table once `raiden_platform.db.models` is imported."""

import uuid
from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    false,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import UtcDateTime, UuidString, utcnow

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def str_enum(cls: type[StrEnum], name: str) -> Enum:
    """A VARCHAR column type for a StrEnum, checked by a CHECK constraint."""
    # VARCHAR plus a CHECK constraint on both backends: no native PostgreSQL enum types,
    # which are painful to migrate.
    return Enum(
        cls,
        name=name,
        native_enum=False,
        create_constraint=True,
        length=16,
        values_callable=lambda members: [m.value for m in members],
        validate_strings=True,
    )


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UtcDateTime(), uuid.UUID: UuidString()}


class Rig(Base):
    __tablename__ = "rigs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Teacher(Base):
    __tablename__ = "teachers"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Task(Base):
    __tablename__ = "tasks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    instruction: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class _Snapshot:
    """The columns of a JSON snapshot deduplicated by its content hash."""

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class CameraConfig(_Snapshot, Base):
    """A snapshot of a rig's camera configuration, deduplicated by content hash."""

    __tablename__ = "camera_configs"


class Calibration(_Snapshot, Base):
    """A snapshot of a calibration result, deduplicated by content hash."""

    __tablename__ = "calibrations"


class Episode(Base):
    """One demonstration. Its identity is the UUID, never its path."""

    __tablename__ = "episodes"
    __table_args__ = (
        Index("ix_episodes_task_id_episode_index", "task_id", "episode_index"),
        Index("ix_episodes_processing_state_claimed_at", "processing_state", "claimed_at"),
        Index("ix_episodes_created_at", "created_at"),
        Index("ix_episodes_task_id_created_at", "task_id", "created_at"),
        # Covers the per-task summary, so it is an index-only scan.
        Index(
            "ix_episodes_task_summary",
            "task_id",
            "verdict",
            "recording_state",
            "processing_state",
            "created_at",
        ),
        # The console's list sorted by frames or duration (db.browse's sort keys).
        Index("ix_episodes_sort_frames", text("coalesce(processed_frame_count, -1)"), "id"),
        Index("ix_episodes_sort_duration", text("coalesce(duration_s, -1.0)"), "id"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id"))
    teacher_id: Mapped[int] = mapped_column(ForeignKey("teachers.id"), index=True)
    rig_id: Mapped[int] = mapped_column(ForeignKey("rigs.id"), index=True)
    camera_config_id: Mapped[int | None] = mapped_column(ForeignKey("camera_configs.id"))
    calibration_id: Mapped[int | None] = mapped_column(ForeignKey("calibrations.id"))
    episode_index: Mapped[int] = mapped_column(Integer)
    raw_path: Mapped[str] = mapped_column(String(512))
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    duration_s: Mapped[float | None] = mapped_column(Float)
    robot_frame_count: Mapped[int | None] = mapped_column(Integer)
    robot_hz: Mapped[float | None] = mapped_column(Float)
    cameras: Mapped[list[str]] = mapped_column(JSON, default=list)
    recording_state: Mapped[RecordingState] = mapped_column(
        str_enum(RecordingState, "recording_state"), default=RecordingState.RECORDING
    )
    verdict: Mapped[Verdict] = mapped_column(str_enum(Verdict, "verdict"), default=Verdict.PENDING)
    processing_state: Mapped[ProcessingState] = mapped_column(
        str_enum(ProcessingState, "processing_state"), default=ProcessingState.NONE
    )
    processing_error: Mapped[str | None] = mapped_column(Text)
    attempt_count: Mapped[int] = mapped_column(Integer, default=0)
    claimed_by: Mapped[str | None] = mapped_column(String(128))
    claimed_at: Mapped[datetime | None]
    converter_version: Mapped[str | None] = mapped_column(String(64))
    processed_path: Mapped[str | None] = mapped_column(String(512))
    processed_frame_count: Mapped[int | None] = mapped_column(Integer)
    s3_uri: Mapped[str | None] = mapped_column(String(1024))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    # Review (raiden_platform.db.reviews): kept out of datasets without being deleted; the
    # frame ranges [start, stop) to keep (None: every frame); bumped by every review change,
    # so a review form compares-and-sets against the revision it was loaded at.
    excluded: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    keep_ranges: Mapped[list[list[int]] | None] = mapped_column(JSON)
    review_revision: Mapped[int] = mapped_column(Integer, default=0, server_default="0")

    task: Mapped[Task] = relationship(lazy="joined", innerjoin=True)
    teacher: Mapped[Teacher] = relationship(lazy="joined", innerjoin=True)
    rig: Mapped[Rig] = relationship(lazy="joined", innerjoin=True)


# At most one live episode per (task, index): incomplete and discarded rows keep their index
# for the record while a new episode reuses it, so numbering stays dense.
LIVE_EPISODE_INDEX = Index(
    "uq_episodes_task_id_episode_index_live",
    Episode.task_id,
    Episode.episode_index,
    unique=True,
    sqlite_where=text("recording_state IN ('recording', 'recorded')"),
)


class EpisodeReview(Base):
    """One change of one review field of an episode (verdict, note, excluded, keep_ranges):
    who, when, the old and the new value as text. Written only by `db.reviews`."""

    __tablename__ = "episode_reviews"
    __table_args__ = (
        Index("ix_episode_reviews_episode_id_id", "episode_id", "id"),
        CheckConstraint("field IN ('verdict', 'note', 'excluded', 'keep_ranges')", name="field"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    revision: Mapped[int] = mapped_column(Integer)  # the episode's review_revision it made
    field: Mapped[str] = mapped_column(String(16))
    old_value: Mapped[str | None] = mapped_column(Text)
    new_value: Mapped[str | None] = mapped_column(Text)
    reviewer: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
