"""Which episode exports need their frames checked again: an incremental verify decodes and
compares only the exports no published release holds (`raiden_platform.datasets.verify`).

A release's build also names the part it joins at each position (the SHA-256 of the part's
manifest.json): a published position is trusted then only when that release was written from
the very same part. A part re-exported under the same export key (with `verify=False`, say)
has another manifest, so it is decoded; so is every position of a release recorded before
the hashes were (NULL)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from raiden_platform.db.models import DatasetRelease, DatasetReleaseEpisode
from raiden_platform.db.releases import PUBLISHED

_BATCH = 500


def _published(export_keys: list[str], except_content_key: str | None) -> Select[str, str | None]:
    query = (
        select(DatasetReleaseEpisode.export_key, DatasetReleaseEpisode.part_manifest_sha256)
        .join(DatasetRelease, DatasetRelease.id == DatasetReleaseEpisode.release_id)
        .where(DatasetRelease.state == PUBLISHED, DatasetReleaseEpisode.export_key.in_(export_keys))
        .distinct()
    )
    if except_content_key is not None:
        query = query.where(DatasetRelease.content_key != except_content_key)
    return query


def published_export_keys(
    session: Session, export_keys: list[str], *, except_content_key: str | None = None
) -> set[str]:
    """Which of `export_keys` are in a published release (any dataset's, other than the one
    with `except_content_key`): exports that passed the verifier's checks on their frames, so
    an incremental verify need not decode them again."""
    found: set[str] = set()
    for start in range(0, len(export_keys), _BATCH):
        rows = session.execute(_published(export_keys[start : start + _BATCH], except_content_key))
        found.update(key for key, _ in rows)
    return found


def published_parts(
    session: Session, export_keys: list[str], *, except_content_key: str | None = None
) -> set[tuple[str, str]]:
    """The (export key, part manifest SHA-256) pairs of `export_keys` that a published
    release was written from (rows without a recorded hash are left out: never trusted)."""
    found: set[tuple[str, str]] = set()
    for start in range(0, len(export_keys), _BATCH):
        rows = session.execute(_published(export_keys[start : start + _BATCH], except_content_key))
        found.update((key, digest) for key, digest in rows if digest is not None)
    return found


def positions_to_check(
    session: Session,
    export_keys: list[str],
    part_manifests: list[str] | None = None,
    **kwargs: Any,
) -> list[int]:
    """The positions of the exports an incremental verify decodes. With `part_manifests` (a
    build: the SHA-256 of the manifest of the part at each position), those no published
    release was written from with that very part (`published_parts`); without (a release
    directory's own verify), those no published release holds (`published_export_keys`)."""
    if part_manifests is None:
        trusted = published_export_keys(session, export_keys, **kwargs)
        return [i for i, key in enumerate(export_keys) if key not in trusted]
    if len(part_manifests) != len(export_keys):
        raise ValueError("one part manifest hash per export key")
    parts = published_parts(session, export_keys, **kwargs)
    return [
        i
        for i, pair in enumerate(zip(export_keys, part_manifests, strict=True))
        if pair not in parts
    ]
