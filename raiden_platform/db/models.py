"""SQLAlchemy 2 models. The schema itself is created only by the Alembic migrations in
`migrations/`; a test checks that these models and the migrations agree.

The catalog, episode and review models live in `episode_models` (what `raiden status` and
`raiden label` load) and are re-exported here; import them from here."""

import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column

from raiden_platform.db.episode_models import (
    LIVE_EPISODE_INDEX,
    NAMING_CONVENTION,
    Base,
    Calibration,
    CameraConfig,
    Episode,
    EpisodeReview,
    Rig,
    Task,
    Teacher,
    str_enum,
)
from raiden_platform.db.states import FileKind
from raiden_platform.db.types import utcnow

__all__ = [
    "FAILED_CHECKS_INDEX", "LIVE_EPISODE_INDEX", "NAMING_CONVENTION", "Base", "Calibration",
    "CameraConfig", "Dataset", "DatasetRelease", "DatasetReleaseEpisode", "Episode",
    "EpisodeFile", "EpisodeReview", "ProcessingRun", "Rig", "Task", "Teacher", "ValidationCheck",
    "use_postgresql",
]  # fmt: skip


class EpisodeFile(Base):
    __tablename__ = "episode_files"
    __table_args__ = (UniqueConstraint("episode_id", "kind", "relative_path"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    kind: Mapped[FileKind] = mapped_column(str_enum(FileKind, "file_kind"))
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
    #: sha256 of the part's manifest.json the release was written from (NULL: not recorded)
    part_manifest_sha256: Mapped[str | None] = mapped_column(String(64))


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
