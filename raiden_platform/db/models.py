"""SQLAlchemy 2 models. The schema itself is created only by the Alembic migrations in
`migrations/`; a test checks that these models and the migrations agree."""

import uuid
from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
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
    UniqueConstraint,
    false,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from raiden_platform.db.states import FileKind, ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import UtcDateTime, UuidString, utcnow

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def _enum(cls: type[StrEnum], name: str) -> Enum:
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


class CameraConfig(Base):
    """A snapshot of a rig's camera configuration, deduplicated by content hash."""

    __tablename__ = "camera_configs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Calibration(Base):
    """A snapshot of a calibration result, deduplicated by content hash."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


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
        _enum(RecordingState, "recording_state"), default=RecordingState.RECORDING
    )
    verdict: Mapped[Verdict] = mapped_column(_enum(Verdict, "verdict"), default=Verdict.PENDING)
    processing_state: Mapped[ProcessingState] = mapped_column(
        _enum(ProcessingState, "processing_state"), default=ProcessingState.NONE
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


class EpisodeFile(Base):
    __tablename__ = "episode_files"
    __table_args__ = (UniqueConstraint("episode_id", "kind", "relative_path"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    kind: Mapped[FileKind] = mapped_column(_enum(FileKind, "file_kind"))
    relative_path: Mapped[str] = mapped_column(String(1024))
    bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    s3_key: Mapped[str | None] = mapped_column(String(1024))
    uploaded_at: Mapped[datetime | None]


class ProcessingRun(Base):
    """One stage of processing one episode, as run by a Prefect flow run (or the CLI)."""

    __tablename__ = "processing_runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), index=True
    )
    flow_run_id: Mapped[str | None] = mapped_column(String(64))
    stage: Mapped[str] = mapped_column(String(32))
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[datetime | None]
    outcome: Mapped[str] = mapped_column(String(16), default="running")
    error: Mapped[str | None] = mapped_column(Text)
    converter_version: Mapped[str | None] = mapped_column(String(64))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class ValidationCheck(Base):
    __tablename__ = "validation_checks"
    __table_args__ = (
        Index(
            "ix_validation_checks_episode_id_processing_run_id", "episode_id", "processing_run_id"
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    processing_run_id: Mapped[int | None] = mapped_column(
        ForeignKey("processing_runs.id", ondelete="CASCADE")
    )
    name: Mapped[str] = mapped_column(String(64))
    passed: Mapped[bool] = mapped_column(Boolean)
    severity: Mapped[str] = mapped_column(String(16), default="error")
    measured_value: Mapped[float | None] = mapped_column(Float)
    threshold: Mapped[float | None] = mapped_column(Float)
    message: Mapped[str] = mapped_column(Text, default="")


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


# The console's failed-check filter reads only failed checks: a small partial index.
FAILED_CHECKS_INDEX = Index(
    "ix_validation_checks_failed",
    ValidationCheck.name,
    ValidationCheck.episode_id,
    ValidationCheck.processing_run_id,
    sqlite_where=text("passed = 0"),  # how SQLAlchemy writes "not passed" there
)
# --- dataset releases (raiden_platform.db.datasets; migration 0004) ---


class Dataset(Base):
    """A named selection of episodes (`selection`) and how to export it (`export_options`)."""

    __tablename__ = "datasets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    selection: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    export_options: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class DatasetRelease(Base):
    """One version of a dataset: a frozen list of episodes (with the conversion of each) in one
    format. `content_key` is a hash over those conversion keys and the export parameters."""

    __tablename__ = "dataset_releases"
    __table_args__ = (
        UniqueConstraint("dataset_id", "version"),
        Index("ix_dataset_releases_dataset_id_content_key", "dataset_id", "content_key"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    state: Mapped[str] = mapped_column(String(16), default="building")
    format: Mapped[str] = mapped_column(String(16))
    converter_version: Mapped[str] = mapped_column(String(32))
    content_key: Mapped[str] = mapped_column(String(64))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    uri: Mapped[str | None] = mapped_column(String(1024))
    manifest_sha256: Mapped[str | None] = mapped_column(String(64))
    episode_count: Mapped[int] = mapped_column(Integer, default=0)
    frame_count: Mapped[int] = mapped_column(BigInteger, default=0)
    size_bytes: Mapped[int | None] = mapped_column(BigInteger)
    max_time_error_ns: Mapped[int | None] = mapped_column(BigInteger)
    filled_rows: Mapped[int | None] = mapped_column(Integer)
    error: Mapped[str | None] = mapped_column(Text)
    flow_run_id: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    published_at: Mapped[datetime | None]


class DatasetReleaseEpisode(Base):
    """An episode of a release: its place, the conversion used and its rows in the export."""

    __tablename__ = "dataset_release_episodes"
    __table_args__ = (
        UniqueConstraint("release_id", "episode_id"),
        Index("ix_dataset_release_episodes_episode_id", "episode_id"),
    )

    release_id: Mapped[int] = mapped_column(
        ForeignKey("dataset_releases.id", ondelete="CASCADE"), primary_key=True
    )
    position: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("episodes.id"))
    conversion_key: Mapped[str] = mapped_column(String(64))
    export_key: Mapped[str] = mapped_column(String(64))
    row_from: Mapped[int | None] = mapped_column(BigInteger)
    row_to: Mapped[int | None] = mapped_column(BigInteger)
    source_frames: Mapped[int | None] = mapped_column(Integer)


#: The partial indexes' WHERE on PostgreSQL. `postgresql_where=` in the Index calls above
#: would make SQLAlchemy import its PostgreSQL dialect package (every driver module in it) to
#: check the keyword, in every process, SQLite ones too: a fifth of what `raiden status` costs
#: beyond its libraries. `make_engine` sets them when it makes a PostgreSQL engine.
_POSTGRESQL_WHERE = (
    (LIVE_EPISODE_INDEX, "recording_state IN ('recording', 'recorded')"),
    (FAILED_CHECKS_INDEX, "NOT passed"),
)


def use_postgresql() -> None:
    """Give the partial indexes their PostgreSQL WHERE (idempotent; loads the dialect)."""
    for index, where in _POSTGRESQL_WHERE:
        if index.dialect_options["postgresql"]["where"] is None:
            index.dialect_kwargs["postgresql_where"] = text(where)
