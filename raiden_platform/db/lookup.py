"""Finding an episode as a person names it (`raiden_platform.episode_ref`), on the Core tables:
by UUID, by a unique UUID prefix, or by `task/index` (the newest episode with that index).

`episodes.resolve_episode` gives the mapped episode this finds; `raiden label` uses this
alone, with `db.reviews`, and so maps no class (tests/cli/test_lazy_imports.py)."""

from __future__ import annotations

import uuid
from typing import NamedTuple

from sqlalchemy import String, cast, func, select
from sqlalchemy.orm import Session

from raiden_platform import episode_ref
from raiden_platform.db.states import RecordingState, Verdict
from raiden_platform.db.tables import EPISODES, RIGS, TASKS
from raiden_platform.errors import NotFoundError


class FoundEpisode(NamedTuple):
    """What names an episode, and the states a command checks before it changes one."""

    id: uuid.UUID
    task: str
    episode_index: int
    rig: str
    verdict: Verdict
    recording_state: RecordingState

    @property
    def label(self) -> str:
        return f"{self.task}/{self.episode_index:04d}"


_FOUND = (
    select(EPISODES.c.id, TASKS.c.name, EPISODES.c.episode_index, RIGS.c.name,
           EPISODES.c.verdict, EPISODES.c.recording_state)
    .join_from(EPISODES, TASKS, TASKS.c.id == EPISODES.c.task_id)
    .join(RIGS, RIGS.c.id == EPISODES.c.rig_id)
)  # fmt: skip


def resolve(session: Session, ref: str) -> FoundEpisode:
    """The episode `ref` names, or `episode_ref.unknown(ref)` / `ambiguous` (a UserError)."""
    parsed = episode_ref.parse(ref)
    if isinstance(parsed, episode_ref.TaskIndex):
        query = _FOUND.where(
            TASKS.c.name == parsed.task, EPISODES.c.episode_index == parsed.index
        ).order_by(EPISODES.c.created_at.desc())
        matches = session.execute(query.limit(1)).all()
    elif parsed.whole is not None:
        matches = session.execute(_FOUND.where(EPISODES.c.id == parsed.whole)).all()
    else:
        digits = func.replace(cast(EPISODES.c.id, String), "-", "")
        matches = session.execute(_FOUND.where(digits.like(parsed.digits + "%")).limit(3)).all()
        if len(matches) > 1:
            labels = [f"{m[1]}/{m[2]:04d}" for m in matches[:2]]
            raise episode_ref.ambiguous(ref, labels + (["..."] if len(matches) > 2 else []))
    if not matches:
        raise episode_ref.unknown(ref)
    return FoundEpisode._make(matches[0])


def unknown_id(episode_id: uuid.UUID | str) -> NotFoundError:
    """What a command says of an episode id that names none (by then it was deleted)."""
    return NotFoundError("episode", str(episode_id), "see `raiden status`")
