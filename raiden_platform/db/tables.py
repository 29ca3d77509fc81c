"""The tables every command reads, as SQLAlchemy Core tables: the catalog (rigs, teachers,
tasks, camera and calibration snapshots), episodes and their review history (59 of the 120
columns). `db/episode_models.py` maps its classes onto these, and `db/models.py` declares
the rest on the same `METADATA`.

Defined once, here, in Core: building these tables costs about a third of declaring the same
columns on mapped classes, and the classes then add only their mappers (`raiden label`).
`raiden status` builds neither: `db/status.py` reads through handles of the few columns it
needs (tests/cli/test_lazy_imports.py)."""

import uuid
from enum import StrEnum

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Column,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    false,
    text,
)

from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.types import UtcDateTime, UuidString, utcnow

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: Every table, once `raiden_platform.db.models` is imported (it declares the rest here).
METADATA = MetaData(naming_convention=NAMING_CONVENTION)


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


def _created_at() -> Column[object]:
    return Column("created_at", UtcDateTime(), nullable=False, default=utcnow)


def _named(name: str, *columns: Column[object]) -> Table:
    """A catalog table: unique names (and `columns`)."""
    return Table(
        name,
        METADATA,
        Column("id", Integer, primary_key=True),
        Column("name", String(64), nullable=False, unique=True),
        *columns,
        _created_at(),
    )


def _snapshot(name: str) -> Table:
    """A JSON snapshot deduplicated by its content hash."""
    return Table(
        name,
        METADATA,
        Column("id", Integer, primary_key=True),
        Column("sha256", String(64), nullable=False, unique=True),
        Column("data", JSON, nullable=False),
        _created_at(),
    )


RIGS = _named("rigs")
TEACHERS = _named("teachers")
TASKS = _named("tasks", Column("instruction", Text, nullable=False, default=""))
CAMERA_CONFIGS = _snapshot("camera_configs")
CALIBRATIONS = _snapshot("calibrations")

#: One demonstration. Its identity is the UUID, never its path.
EPISODES = Table(
    "episodes",
    METADATA,
    Column("id", UuidString(), primary_key=True, default=uuid.uuid4),
    Column("task_id", Integer, ForeignKey("tasks.id"), nullable=False),
    Column("teacher_id", Integer, ForeignKey("teachers.id"), nullable=False, index=True),
    Column("rig_id", Integer, ForeignKey("rigs.id"), nullable=False, index=True),
    Column("camera_config_id", Integer, ForeignKey("camera_configs.id")),
    Column("calibration_id", Integer, ForeignKey("calibrations.id")),
    Column("episode_index", Integer, nullable=False),
    Column("raw_path", String(512), nullable=False),
    Column("started_at", UtcDateTime()),
    Column("ended_at", UtcDateTime()),
    Column("duration_s", Float),
    Column("robot_frame_count", Integer),
    Column("robot_hz", Float),
    Column("cameras", JSON, nullable=False, default=list),
    Column("recording_state", str_enum(RecordingState, "recording_state"), nullable=False,
           default=RecordingState.RECORDING),
    Column("verdict", str_enum(Verdict, "verdict"), nullable=False, default=Verdict.PENDING),
    Column("processing_state", str_enum(ProcessingState, "processing_state"), nullable=False,
           default=ProcessingState.NONE),
    Column("processing_error", Text),
    Column("attempt_count", Integer, nullable=False, default=0),
    Column("claimed_by", String(128)),
    Column("claimed_at", UtcDateTime()),
    Column("converter_version", String(64)),
    Column("processed_path", String(512)),
    Column("processed_frame_count", Integer),
    Column("s3_uri", String(1024)),
    Column("created_at", UtcDateTime(), nullable=False, default=utcnow),
    Column("updated_at", UtcDateTime(), nullable=False, default=utcnow, onupdate=utcnow),
    # Review (raiden_platform.db.reviews): kept out of datasets without being deleted; the
    # frame ranges [start, stop) to keep (None: every frame); bumped by every review change,
    # so a review form compares-and-sets against the revision it was loaded at.
    Column("excluded", Boolean, nullable=False, default=False, server_default=false()),
    Column("keep_ranges", JSON),
    Column("review_revision", Integer, nullable=False, default=0, server_default="0"),
    Index("ix_episodes_task_id_episode_index", "task_id", "episode_index"),
    Index("ix_episodes_processing_state_claimed_at", "processing_state", "claimed_at"),
    Index("ix_episodes_created_at", "created_at"),
    Index("ix_episodes_task_id_created_at", "task_id", "created_at"),
    # Covers the per-task summary, so it is an index-only scan.
    Index("ix_episodes_task_summary", "task_id", "verdict", "recording_state",
          "processing_state", "created_at"),
    # The console's list sorted by frames or duration (db.browse's sort keys).
    Index("ix_episodes_sort_frames", text("coalesce(processed_frame_count, -1)"), "id"),
    Index("ix_episodes_sort_duration", text("coalesce(duration_s, -1.0)"), "id"),
)  # fmt: skip

# At most one live episode per (task, index): incomplete and discarded rows keep their index
# for the record while a new episode reuses it, so numbering stays dense.
LIVE_EPISODE_INDEX = Index(
    "uq_episodes_task_id_episode_index_live",
    EPISODES.c.task_id,
    EPISODES.c.episode_index,
    unique=True,
    sqlite_where=text("recording_state IN ('recording', 'recorded')"),
)

#: One change of one review field of an episode (verdict, note, excluded, keep_ranges): who,
#: when, the old and the new value as text. Written only by `db.reviews`.
EPISODE_REVIEWS = Table(
    "episode_reviews",
    METADATA,
    Column("id", Integer, primary_key=True),
    Column("episode_id", UuidString(), ForeignKey("episodes.id", ondelete="CASCADE"),
           nullable=False),
    Column("revision", Integer, nullable=False),  # the episode's review_revision it made
    Column("field", String(16), nullable=False),
    Column("old_value", Text),
    Column("new_value", Text),
    Column("reviewer", String(128), nullable=False),
    _created_at(),
    Index("ix_episode_reviews_episode_id_id", "episode_id", "id"),
    CheckConstraint("field IN ('verdict', 'note', 'excluded', 'keep_ranges')", name="field"),
)  # fmt: skip
