"""Everything the database holds about one episode, for `raiden show`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from raiden_platform.db.models import (
    Episode,
    EpisodeFile,
    EpisodeReview,
    ProcessingRun,
    ValidationCheck,
)

#: Episode columns shown as fields, in this order (ids of joined rows are shown by name).
FIELDS = [
    "id", "episode_index", "recording_state", "verdict", "processing_state",
    "processing_error", "attempt_count", "claimed_by", "claimed_at", "started_at",
    "ended_at", "duration_s", "robot_frame_count", "robot_hz", "cameras",
    "converter_version", "processed_frame_count", "excluded", "keep_ranges",
    "review_revision", "raw_path", "processed_path", "s3_uri", "created_at", "updated_at",
]  # fmt: skip


@dataclass
class EpisodeDetail:
    episode: Episode
    files: list[EpisodeFile] = field(default_factory=list)
    checks: list[ValidationCheck] = field(default_factory=list)
    runs: list[ProcessingRun] = field(default_factory=list)
    reviews: list[EpisodeReview] = field(default_factory=list)

    def fields(self) -> dict[str, Any]:
        e = self.episode
        out: dict[str, Any] = {"task": e.task.name, "instruction": e.task.instruction,
                               "teacher": e.teacher.name, "rig": e.rig.name}  # fmt: skip
        out.update({name: getattr(e, name) for name in FIELDS})
        return out


def episode_detail(session: Session, episode: Episode) -> EpisodeDetail:
    def rows(model: Any, *order: Any) -> list[Any]:
        return list(session.scalars(select(model).where(model.episode_id == episode.id)
                                    .order_by(*order)))  # fmt: skip

    return EpisodeDetail(
        episode,
        files=rows(EpisodeFile, EpisodeFile.kind, EpisodeFile.relative_path),
        checks=_latest_checks(rows(ValidationCheck, ValidationCheck.id)),
        runs=rows(ProcessingRun, ProcessingRun.started_at, ProcessingRun.id),
        reviews=rows(EpisodeReview, EpisodeReview.created_at, EpisodeReview.id),
    )


def _latest_checks(checks: list[ValidationCheck]) -> list[ValidationCheck]:
    """The checks of the latest validation (they carry its processing run)."""
    if not checks:
        return []
    latest = checks[-1].processing_run_id
    return [c for c in checks if c.processing_run_id == latest]
