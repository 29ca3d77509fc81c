"""Reviewing episodes: verdict, notes, exclusion from datasets and keep-ranges, with a history.

Every change is written in one transaction as (a) a conditional UPDATE of the episode on the
review revision the reviewer saw, which it bumps, and (b) one `episode_reviews` row per field
that changed, naming who, when, the old and the new value. A form loaded before someone else's
change therefore changes nothing (StaleReviewError), as the flows' compare-and-set does for
processing. Verdicts go through the state machine (`states.check_verdict`).

It runs on the Core tables (`db/tables.py`), so `raiden label` maps no class; a mapped
episode the session holds is refreshed after a change, as the ORM would have it.

Keep-ranges are frame ranges `[start, stop)` of the processed episode (Python slice
semantics, frame numbers as in `rgb/<camera>/<frame>.png` and the rows of `lowdim.npz`),
sorted and disjoint; None keeps every frame. Datasets read all of it through `curation_of`.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Row, insert, select, update
from sqlalchemy.orm import Session

from raiden_platform.db import lookup, states
from raiden_platform.db.states import Verdict
from raiden_platform.db.tables import EPISODE_REVIEWS, EPISODES
from raiden_platform.db.types import utcnow
from raiden_platform.errors import StaleReviewError, UserError

MAX_NOTE_CHARS = 4000
MAX_REVIEWER_CHARS = 128
MAX_KEEP_RANGES = 64
KEEP_ALL_TEXT = "all"

KeepRanges = tuple[tuple[int, int], ...]
_RANGE = re.compile(r"(\d{0,9}):(\d{0,9})")


def parse_keep_ranges(text: str, frame_count: int | None = None) -> KeepRanges | None:
    """`"12:480, 500:"` -> ((12, 480), (500, frame_count)); "" or "all" -> None (every frame).
    An open start is 0, an open stop the frame count (which must then be known). Touching
    ranges are merged; overlapping, empty, reversed or out-of-range ones are refused."""
    text = text.strip()
    if text in ("", KEEP_ALL_TEXT):
        return None
    parts = [p for p in re.split(r"[,\s]+", text) if p]
    if len(parts) > MAX_KEEP_RANGES:
        raise UserError(f"at most {MAX_KEEP_RANGES} keep-ranges, got {len(parts)}")
    ranges: list[tuple[int, int]] = []
    for part in parts:
        match = _RANGE.fullmatch(part)
        if match is None:
            raise UserError(
                f"keep-range {part[:40]!r} is not START:STOP (frames START..STOP-1, e.g. 12:480)"
            )
        start = int(match[1]) if match[1] else 0
        if match[2]:
            stop = int(match[2])
        elif frame_count is not None:
            stop = frame_count
        else:
            raise UserError(f"keep-range {part!r} has no stop and the frame count is unknown")
        if stop <= start:
            raise UserError(f"keep-range {part!r} is empty: STOP must be greater than START")
        if frame_count is not None and stop > frame_count:
            raise UserError(
                f"keep-range {part!r} ends after the last frame (the episode has "
                f"{frame_count} frames, 0..{frame_count - 1})"
            )
        ranges.append((start, stop))
    ranges.sort()
    merged: list[tuple[int, int]] = [ranges[0]]
    for start, stop in ranges[1:]:
        last_start, last_stop = merged[-1]
        if start < last_stop:
            raise UserError(f"keep-ranges {last_start}:{last_stop} and {start}:{stop} overlap")
        if start == last_stop:
            merged[-1] = (last_start, stop)
        else:
            merged.append((start, stop))
    if frame_count is not None and merged == [(0, frame_count)]:
        return None  # the whole episode
    return tuple(merged)


def format_keep_ranges(ranges: KeepRanges | None) -> str:
    if not ranges:
        return KEEP_ALL_TEXT
    return ",".join(f"{start}:{stop}" for start, stop in ranges)


def stored_ranges(value: list[list[int]] | None) -> KeepRanges | None:
    return tuple((int(a), int(b)) for a, b in value) if value else None


@dataclass(frozen=True, slots=True)
class ReviewChange:
    """What a reviewer asks for; None leaves a field as it is. `keep_ranges=()` keeps every
    frame again."""

    verdict: Verdict | None = None
    note: str | None = None
    excluded: bool | None = None
    keep_ranges: KeepRanges | None = None


@dataclass(frozen=True, slots=True)
class ReviewEntry:
    """One row of an episode's review history."""

    id: int
    episode_id: uuid.UUID
    revision: int
    field: str
    old_value: str | None
    new_value: str | None
    reviewer: str
    created_at: datetime


_REVIEWED = select(EPISODES.c.review_revision, EPISODES.c.verdict, EPISODES.c.recording_state,
                   EPISODES.c.excluded, EPISODES.c.keep_ranges,
                   EPISODES.c.processed_frame_count)  # fmt: skip


def _current(session: Session, episode_id: uuid.UUID) -> Row[Any]:
    """The episode's review fields as the database holds them now, or NotFoundError."""
    found = session.execute(_REVIEWED.where(EPISODES.c.id == episode_id)).one_or_none()
    if found is None:
        raise lookup.unknown_id(episode_id)
    return found


def _refresh_mapped(session: Session, episode_id: uuid.UUID) -> None:
    """A mapped episode the session holds reads what was just written."""
    for mapped in list(session.identity_map.values()):
        if (
            getattr(mapped, "__table__", None) is EPISODES
            and getattr(mapped, "id", None) == episode_id
        ):
            session.refresh(mapped)


def _check_reviewer(reviewer: str) -> str:
    reviewer = reviewer.strip()
    if not reviewer or len(reviewer) > MAX_REVIEWER_CHARS:
        raise UserError(f"the reviewer's name must be 1-{MAX_REVIEWER_CHARS} characters")
    return reviewer


def review(
    session: Session,
    episode_id: uuid.UUID,
    change: ReviewChange,
    *,
    reviewer: str,
    expected_revision: int | None = None,
) -> list[ReviewEntry]:
    """Apply `change` and record it; returns the history rows written (none if nothing
    differs from the episode as it is). With `expected_revision` (the revision the reviewer's
    form was loaded at), a newer review makes it StaleReviewError and nothing changes; without
    it, the change compares-and-sets against the revision read here."""
    reviewer = _check_reviewer(reviewer)
    episode = _current(session, episode_id)
    revision = episode.review_revision
    if expected_revision is not None and expected_revision != revision:
        raise _stale(session, episode_id)
    values: dict[str, object] = {}
    fields: list[tuple[str, str | None, str | None]] = []
    if change.verdict is not None and change.verdict is not episode.verdict:
        states.check_verdict(episode.recording_state, str(episode_id))
        values["verdict"] = change.verdict
        fields.append(("verdict", episode.verdict.value, change.verdict.value))
    if change.excluded is not None and change.excluded != episode.excluded:
        values["excluded"] = change.excluded
        fields.append(("excluded", _flag(episode.excluded), _flag(change.excluded)))
    if change.keep_ranges is not None:
        _check_ranges(change.keep_ranges, episode.processed_frame_count)
        wanted = change.keep_ranges or None
        current = stored_ranges(episode.keep_ranges)
        if wanted != current:
            values["keep_ranges"] = [list(r) for r in wanted] if wanted else None
            fields.append(("keep_ranges", format_keep_ranges(current), format_keep_ranges(wanted)))
    if change.note is not None and change.note.strip():
        note = change.note.strip()
        if len(note) > MAX_NOTE_CHARS:
            raise UserError(f"a note is at most {MAX_NOTE_CHARS} characters, got {len(note)}")
        fields.append(("note", None, note))
    if not fields:
        return []
    now = utcnow()
    result = session.execute(
        update(EPISODES)
        .where(EPISODES.c.id == episode_id, EPISODES.c.review_revision == revision)
        .values(**values, review_revision=revision + 1, updated_at=now)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        raise _stale(session, episode_id)
    written = []
    for name, old, new in fields:
        entry: dict[str, Any] = dict(
            episode_id=episode_id, revision=revision + 1, field=name, old_value=old,
            new_value=new, reviewer=reviewer, created_at=now,
        )  # fmt: skip
        result = session.execute(insert(EPISODE_REVIEWS).values(**entry))
        (row_id,) = result.inserted_primary_key  # type: ignore[attr-defined]
        written.append(ReviewEntry(id=row_id, **entry))
    _refresh_mapped(session, episode_id)
    return written


def _flag(value: bool) -> str:
    return "true" if value else "false"


def _check_ranges(ranges: KeepRanges, frame_count: int | None) -> None:
    """Ranges built in code get the checks parsed ones get."""
    if ranges:
        parsed = parse_keep_ranges(format_keep_ranges(ranges), frame_count)
        if parsed is not None and parsed != tuple(ranges):
            raise UserError(f"keep-ranges {format_keep_ranges(ranges)} must be sorted and apart")


def _stale(session: Session, episode_id: uuid.UUID) -> StaleReviewError:
    reviews = EPISODE_REVIEWS.c
    latest = session.execute(
        select(reviews.reviewer, reviews.created_at)
        .where(reviews.episode_id == episode_id)
        .order_by(reviews.id.desc())
        .limit(1)
    ).first()
    by = f" by {latest.reviewer} at {latest.created_at:%Y-%m-%d %H:%M:%S} UTC" if latest else ""
    return StaleReviewError(
        f"episode {episode_id} was reviewed again{by} since this form was loaded; nothing "
        "was changed: reload it and try again"
    )


def history(session: Session, episode_id: uuid.UUID, limit: int | None = None) -> list[ReviewEntry]:
    """The episode's review history, newest first."""
    query = (
        select(EPISODE_REVIEWS)  # its columns are ReviewEntry's fields, in order
        .where(EPISODE_REVIEWS.c.episode_id == episode_id)
        .order_by(EPISODE_REVIEWS.c.id.desc())
    )
    rows = session.execute(query.limit(limit) if limit else query)
    return [ReviewEntry(**row._asdict()) for row in rows]


# --- what datasets read -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Curation:
    """What review decided about an episode for dataset building."""

    episode_id: uuid.UUID
    verdict: Verdict
    excluded: bool
    keep_ranges: KeepRanges | None  # None: every frame

    def kept_frames(self, frame_count: int) -> list[int]:
        """The frame numbers to keep of an episode with `frame_count` frames (none if the
        episode is excluded)."""
        if self.excluded:
            return []
        if self.keep_ranges is None:
            return list(range(frame_count))
        return [i for start, stop in self.keep_ranges for i in range(start, min(stop, frame_count))]


def curation_of(session: Session, episode_ids: Iterable[uuid.UUID]) -> dict[uuid.UUID, Curation]:
    """Is each episode excluded from datasets, and which frames does it keep: one query for
    any number of episodes (in chunks, under every backend's parameter limit). Unknown ids
    are absent from the result."""
    ids: Sequence[uuid.UUID] = list(dict.fromkeys(episode_ids))
    found: dict[uuid.UUID, Curation] = {}
    for start in range(0, len(ids), 500):
        episode = EPISODES.c
        query = select(episode.id, episode.verdict, episode.excluded, episode.keep_ranges).where(
            episode.id.in_(ids[start : start + 500])
        )
        for row in session.execute(query):
            found[row.id] = Curation(row.id, row.verdict, bool(row.excluded),
                                     stored_ranges(row.keep_ranges))  # fmt: skip
    return found
