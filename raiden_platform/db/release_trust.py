"""Which episode exports need their frames checked again: an incremental verify decodes and
compares only the exports no published release holds (`raiden_platform.datasets.verify`)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from raiden_platform.db.models import DatasetRelease, DatasetReleaseEpisode
from raiden_platform.db.releases import PUBLISHED


def published_export_keys(
    session: Session, export_keys: list[str], *, except_content_key: str | None = None
) -> set[str]:
    """Which of `export_keys` are in a published release (any dataset's, other than the one
    with `except_content_key`): exports that passed the verifier's checks on their frames, so
    an incremental verify need not decode them again."""
    found: set[str] = set()
    for start in range(0, len(export_keys), 500):
        query = (
            select(DatasetReleaseEpisode.export_key)
            .join(DatasetRelease, DatasetRelease.id == DatasetReleaseEpisode.release_id)
            .where(
                DatasetRelease.state == PUBLISHED,
                DatasetReleaseEpisode.export_key.in_(export_keys[start : start + 500]),
            )
            .distinct()
        )
        if except_content_key is not None:
            query = query.where(DatasetRelease.content_key != except_content_key)
        found.update(session.scalars(query))
    return found


def positions_to_check(session: Session, export_keys: list[str], **kwargs: Any) -> list[int]:
    """The positions of the exports an incremental verify decodes (`published_export_keys`)."""
    trusted = published_export_keys(session, export_keys, **kwargs)
    return [i for i, key in enumerate(export_keys) if key not in trusted]
