"""`episode_files`: the raw and processed files of an episode, their checksums and object keys."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import Row, delete, insert, select, update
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


StoredRow = Row[str, int, int, str]


def _stored(session: Session, episode_id: uuid.UUID, kind: FileKind) -> dict[str, StoredRow]:
    """path -> (id, bytes, sha256) of the episode's `kind` rows, without loading ORM objects
    (a processed episode has thousands)."""
    query = select(EpisodeFile.relative_path, EpisodeFile.id, EpisodeFile.bytes,
                   EpisodeFile.sha256).where(EpisodeFile.episode_id == episode_id,
                                             EpisodeFile.kind == kind)  # fmt: skip
    return {row.relative_path: row for row in session.execute(query)}


def record_files(
    session: Session, episode_id: uuid.UUID, kind: FileKind, files: Sequence[FileRecord]
) -> None:
    """Make the episode's `kind` rows exactly `files`: new ones added, changed ones updated
    (their upload forgotten), vanished ones removed; unchanged ones keep their S3 key. Bulk
    statements, so thousands of files cost milliseconds."""
    existing = _stored(session, episode_id, kind)
    wanted = {f.relative_path: f for f in files}
    gone = [row.id for path, row in existing.items() if path not in wanted]
    if gone:
        session.execute(delete(EpisodeFile).where(EpisodeFile.id.in_(gone)))
    new = [{"episode_id": episode_id, "kind": kind, "relative_path": path,
            "bytes": f.size_bytes, "sha256": f.sha256}
           for path, f in wanted.items() if path not in existing]  # fmt: skip
    changed = [
        {"id": existing[path].id, "bytes": f.size_bytes, "sha256": f.sha256, "s3_key": None,
         "uploaded_at": None}
        for path, f in wanted.items()
        if path in existing and (existing[path].sha256, existing[path].bytes) != (f.sha256,
                                                                                  f.size_bytes)
    ]  # fmt: skip
    if new:
        session.execute(insert(EpisodeFile), new)
    if changed:
        session.execute(update(EpisodeFile), changed)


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
    rows = _stored(session, episode_id, kind)
    unknown = sorted(set(keys) - set(rows))
    if unknown:
        raise ValueError(f"episode {episode_id} has no {kind.value} file {unknown[0]!r}")
    if keys:
        session.execute(update(EpisodeFile), [
            {"id": rows[path].id, "s3_key": key, "uploaded_at": when} for path, key in keys.items()
        ])  # fmt: skip
    return len(keys)
