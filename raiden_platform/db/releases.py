"""Dataset releases: planning a build, its states, and what releases hold.

A release is identified by its content key: a SHA-256 over the format, the export parameters,
the converter (writer) version and the selected episodes with the conversion key of each and
the keep-ranges review set on it (curation: an episode excluded in review is not selected at
all, so excluding, including again or trimming one changes the key). The
same selection over the same conversions gives the same key, so a build whose key is already
published does nothing; a failed or interrupted build with that key is taken up again (same
version); anything else is the next version. Each episode's own export is addressed by its
export key (its conversion key and the export parameters), so a new version re-encodes only
the episodes no earlier build exported with the same parameters.

States: building -> published, or building -> failed (and failed -> building on a retry).
Only `published` releases are complete in the store; old releases are never changed.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select, text, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from raiden_platform.db.datasets import (
    SelectedEpisode,
    Selection,
    get_dataset,
    require_selection,
    select_episodes,
)
from raiden_platform.db.models import (
    Dataset,
    DatasetRelease,
    DatasetReleaseEpisode,
    Episode,
    Task,
)
from raiden_platform.db.reviews import KeepRanges
from raiden_platform.db.types import utcnow
from raiden_platform.errors import ConcurrentUpdateError, NotFoundError, UserError

BUILDING = "building"
PUBLISHED = "published"
FAILED = "failed"
RELEASE_STATES = (BUILDING, PUBLISHED, FAILED)


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def export_key(
    conversion_key: str,
    fmt: str,
    parameters: dict[str, Any],
    writer: str,
    keep_ranges: KeepRanges | None = None,
) -> str:
    """The address of one episode's export: same conversion, format, parameters, writer and
    kept frames. An episode kept whole hashes as before keep-ranges existed."""
    identity: dict[str, Any] = {
        "conversion": conversion_key, "format": fmt, "parameters": parameters, "writer": writer
    }  # fmt: skip
    if keep_ranges is not None:
        identity["keep"] = [list(r) for r in keep_ranges]
    return _digest(identity)


def _episode_identity(episode: SelectedEpisode) -> list[Any]:
    identity: list[Any] = [str(episode.episode_id), episode.conversion_key]
    if episode.keep_ranges is not None:  # whole episodes hash as they always did
        identity.append([list(r) for r in episode.keep_ranges])
    return identity


def content_key(
    fmt: str, parameters: dict[str, Any], writer: str, episodes: list[SelectedEpisode]
) -> str:
    identity = {
        "format": fmt,
        "parameters": parameters,
        "writer": writer,
        "episodes": [_episode_identity(e) for e in episodes],
    }
    return _digest(identity)


@dataclass(frozen=True, slots=True)
class ReleasePlan:
    """What a build has to do. `up_to_date`: a published release already has this content."""

    dataset: str
    release_id: int
    version: int
    content_key: str
    up_to_date: bool
    resumed: bool  # an unpublished release with this key is taken up again
    episodes: list[SelectedEpisode]
    export_keys: list[str]
    uri: str | None


def published_for(
    session: Session, name: str, fmt: str, parameters: dict[str, Any], writer: str
) -> DatasetRelease | None:
    """The published release with the content the dataset's selection makes now, if any
    (read only: what `raiden dataset build` checks before it starts anything)."""
    dataset = get_dataset(session, name)
    selected = select_episodes(session, Selection.from_json(dataset.selection))
    require_selection(dataset, selected)
    key = content_key(fmt, parameters, writer, selected)
    return session.scalar(
        select(DatasetRelease).where(
            DatasetRelease.dataset_id == dataset.id,
            DatasetRelease.content_key == key,
            DatasetRelease.state == PUBLISHED,
        )
    )


def plan_release(
    session: Session, name: str, fmt: str, parameters: dict[str, Any], writer: str
) -> ReleasePlan:
    """Select the dataset's episodes and find or create the release they make (see the module
    doc). UserError when the selection matches nothing; nothing is written then."""
    dataset = get_dataset(session, name)
    selected = select_episodes(session, Selection.from_json(dataset.selection))
    require_selection(dataset, selected)
    key = content_key(fmt, parameters, writer, selected)
    keys = [export_key(e.conversion_key, fmt, parameters, writer, e.keep_ranges) for e in selected]
    existing = session.scalars(
        select(DatasetRelease)
        .where(DatasetRelease.dataset_id == dataset.id, DatasetRelease.content_key == key)
        .order_by(DatasetRelease.version.desc())
    ).all()
    published = next((r for r in existing if r.state == PUBLISHED), None)
    if published is not None:
        return ReleasePlan(
            name, published.id, published.version, key, True, False, selected, keys, published.uri
        )
    if existing:
        release = existing[0]
        release.state, release.error, release.created_at = BUILDING, None, utcnow()
        session.flush()
        return ReleasePlan(
            name, release.id, release.version, key, False, True, selected, keys, release.uri
        )
    release = _new_release(session, dataset, key, fmt, parameters, writer, selected, keys)
    return ReleasePlan(name, release.id, release.version, key, False, False, selected, keys, None)


def _new_release(
    session: Session,
    dataset: Dataset,
    key: str,
    fmt: str,
    parameters: dict[str, Any],
    writer: str,
    selected: list[SelectedEpisode],
    keys: list[str],
) -> DatasetRelease:
    latest = session.scalar(
        select(func.max(DatasetRelease.version)).where(DatasetRelease.dataset_id == dataset.id)
    )
    release = DatasetRelease(
        dataset_id=dataset.id,
        version=int(latest or 0) + 1,
        state=BUILDING,
        format=fmt,
        converter_version=writer,
        content_key=key,
        parameters=parameters,
        episode_count=len(selected),
        frame_count=0,
    )
    try:
        with session.begin_nested():
            session.add(release)
            session.flush()
    except IntegrityError:
        raise ConcurrentUpdateError(
            f"dataset {dataset.name!r}: another build took version {release.version}; retry"
        ) from None
    session.add_all(
        DatasetReleaseEpisode(
            release_id=release.id,
            position=position,
            episode_id=episode.episode_id,
            conversion_key=episode.conversion_key,
            export_key=export,
        )
        for position, (episode, export) in enumerate(zip(selected, keys, strict=True))
    )
    session.flush()
    return release


@dataclass(frozen=True, slots=True)
class EpisodeRows:
    position: int
    row_from: int
    row_to: int
    source_frames: int
    #: sha256 of the manifest.json of the part written at `position` (`release_trust`)
    part_manifest_sha256: str | None = None


def publish_release(
    session: Session,
    release_id: int,
    *,
    uri: str,
    manifest_sha256: str,
    rows: list[EpisodeRows],
    size_bytes: int,
    max_time_error_ns: int | None,
    filled_rows: int | None,
    flow_run_id: str | None = None,
    frame_count: int | None = None,
) -> None:
    """building -> published, with where it is and the rows of each episode. Call only once
    every object is stored and verified. `frame_count` defaults to the rows' end (a
    WebDataset release counts samples instead)."""
    frames = frame_count if frame_count is not None else max((r.row_to for r in rows), default=0)
    _move(
        session,
        release_id,
        BUILDING,
        PUBLISHED,
        uri=uri,
        manifest_sha256=manifest_sha256,
        frame_count=frames,
        size_bytes=size_bytes,
        max_time_error_ns=max_time_error_ns,
        filled_rows=filled_rows,
        flow_run_id=flow_run_id,
        published_at=utcnow(),
        error=None,
    )
    for row in rows:
        session.execute(
            update(DatasetReleaseEpisode)
            .where(
                DatasetReleaseEpisode.release_id == release_id,
                DatasetReleaseEpisode.position == row.position,
            )
            .values(
                row_from=row.row_from,
                row_to=row.row_to,
                source_frames=row.source_frames,
                part_manifest_sha256=row.part_manifest_sha256,
            )
        )


def fail_release(session: Session, release_id: int, error: str) -> None:
    """building -> failed, with the reason (a later build with the same key retries it)."""
    _move(session, release_id, BUILDING, FAILED, error=error)


def _move(session: Session, release_id: int, expected: str, state: str, **values: Any) -> None:
    result = session.execute(
        update(DatasetRelease)
        .where(DatasetRelease.id == release_id, DatasetRelease.state == expected)
        .values(state=state, **values)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        query = select(DatasetRelease.state).where(DatasetRelease.id == release_id)
        current = session.scalar(query)
        raise ConcurrentUpdateError(
            f"release {release_id} is {current}, not {expected}: cannot make it {state}"
        )


def parse_ref(ref: str) -> tuple[str, int | None]:
    """`NAME` or `NAME@VERSION` (`v3` or `3`)."""
    name, _, version = ref.partition("@")
    if not version:
        return name, None
    try:
        return name, int(version.removeprefix("v"))
    except ValueError:
        raise UserError(f"invalid release {ref!r}: use NAME or NAME@VERSION (picks@3)") from None


def get_release(session: Session, name: str, version: int | None = None) -> DatasetRelease:
    """The release `version` of dataset `name`; without a version, the newest published one."""
    dataset = get_dataset(session, name)
    query = select(DatasetRelease).where(DatasetRelease.dataset_id == dataset.id)
    if version is None:
        query = query.where(DatasetRelease.state == PUBLISHED)
    else:
        query = query.where(DatasetRelease.version == version)
    release = session.scalar(query.order_by(DatasetRelease.version.desc()).limit(1))
    if release is None:
        what = f"{name}@{version}" if version is not None else f"{name} (no published release)"
        raise NotFoundError("release", what, f"see `raiden dataset show {name}`")
    return release


def releases_of(session: Session, name: str) -> list[DatasetRelease]:
    dataset = get_dataset(session, name)
    return list(
        session.scalars(
            select(DatasetRelease)
            .where(DatasetRelease.dataset_id == dataset.id)
            .order_by(DatasetRelease.version)
        )
    )


@dataclass(frozen=True, slots=True)
class ReleaseEpisode:
    position: int
    episode_id: uuid.UUID
    label: str
    conversion_key: str
    export_key: str
    row_from: int | None
    row_to: int | None


def release_episodes(session: Session, release_id: int) -> list[ReleaseEpisode]:
    rows = session.execute(
        select(DatasetReleaseEpisode, Task.name, Episode.episode_index)
        .join(Episode, Episode.id == DatasetReleaseEpisode.episode_id)
        .join(Task, Task.id == Episode.task_id)
        .where(DatasetReleaseEpisode.release_id == release_id)
        .order_by(DatasetReleaseEpisode.position)
    ).all()
    return [
        ReleaseEpisode(
            r.position,
            r.episode_id,
            f"{task}/{index:04d}",
            r.conversion_key,
            r.export_key,
            r.row_from,
            r.row_to,
        )
        for r, task, index in rows
    ]


@dataclass(frozen=True, slots=True)
class ReleaseChange:
    change: str  # added, removed, reconverted, trimmed
    episode_id: uuid.UUID
    label: str


def diff_releases(session: Session, name: str, a: int, b: int) -> list[ReleaseChange]:
    """What changed from release `a` to release `b` of dataset `name` (the `release_changes`
    view does the same for consecutive versions)."""
    before = {e.episode_id: e for e in release_episodes(session, get_release(session, name, a).id)}
    after = {e.episode_id: e for e in release_episodes(session, get_release(session, name, b).id)}
    changes = [ReleaseChange("added", i, e.label) for i, e in after.items() if i not in before]
    changes += [ReleaseChange("removed", i, e.label) for i, e in before.items() if i not in after]
    changes += [
        ReleaseChange("reconverted", i, e.label)
        for i, e in after.items()
        if i in before and before[i].conversion_key != e.conversion_key
    ]
    first, second = get_release(session, name, a), get_release(session, name, b)
    if (first.format, first.parameters, first.converter_version) == (
        second.format, second.parameters, second.converter_version
    ):  # fmt: skip
        # Same conversion, same export parameters, another export: review's keep-ranges.
        changes += [
            ReleaseChange("trimmed", i, e.label)
            for i, e in after.items()
            if i in before
            and before[i].conversion_key == e.conversion_key
            and before[i].export_key != e.export_key
        ]
    return sorted(changes, key=lambda c: (c.change, c.label))


def releases_with_episode(session: Session, episode_id: uuid.UUID) -> list[dict[str, Any]]:
    """Rows of the `episode_releases` view for one episode: which releases contain it."""
    query = text(
        "SELECT dataset, version, state, position, conversion_key, row_from, row_to "
        "FROM episode_releases WHERE episode_id = :e ORDER BY dataset, version"
    )
    return [dict(row._mapping) for row in session.execute(query, {"e": str(episode_id)})]
