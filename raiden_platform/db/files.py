"""`episode_files`: the raw and processed files of an episode, their checksums and object keys."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from raiden_platform.db.models import EpisodeFile
from raiden_platform.db.states import FileKind
from raiden_platform.db.types import utcnow


@dataclass(frozen=True, slots=True)
class FileRecord:
    relative_path: str
    size_bytes: int
    sha256: str


def files_of(session: Session, episode_id: uuid.UUID, kind: FileKind) -> list[EpisodeFile]:
    return list(
        session.scalars(
            select(EpisodeFile)
            .where(EpisodeFile.episode_id == episode_id, EpisodeFile.kind == kind)
            .order_by(EpisodeFile.relative_path)
        )
    )


def record_files(
    session: Session, episode_id: uuid.UUID, kind: FileKind, files: Sequence[FileRecord]
) -> None:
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
            session.add(
                EpisodeFile(
                    episode_id=episode_id,
                    kind=kind,
                    relative_path=path,
                    bytes=record.size_bytes,
                    sha256=record.sha256,
                )
            )
        elif found.sha256 != record.sha256 or found.bytes != record.size_bytes:
            found.sha256, found.bytes = record.sha256, record.size_bytes
            found.s3_key, found.uploaded_at = None, None
    session.flush()


def record_uploads(
    session: Session,
    episode_id: uuid.UUID,
    kind: FileKind,
    keys: dict[str, str],
    when: datetime | None = None,
) -> int:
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
