"""How a person names an episode, the same in every command (label, show, discard, convert,
process, view, dataset): its UUID; a unique prefix of its UUID, at least MIN_PREFIX hex
digits (dashes ignored); or TASK/INDEX, the live episode with that index (`pick_cube/3` is
`pick_cube/0003`). Every command that cannot find one says the same line."""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterable
from dataclasses import dataclass

from raiden_platform.errors import NotFoundError, UserError

MIN_PREFIX = 4
#: The help of every EPISODE argument.
HELP = f"Episode: its UUID, a unique UUID prefix ({MIN_PREFIX}+ hex digits) or TASK/INDEX."

_TASK_INDEX = re.compile(r"(?P<task>[A-Za-z0-9_-]{1,64})/(?P<index>\d{1,9})")
_HEX = re.compile(r"[0-9a-f]+")


@dataclass(frozen=True, slots=True)
class TaskIndex:
    task: str
    index: int


@dataclass(frozen=True, slots=True)
class IdPrefix:
    """Lower-case hex digits without dashes; 32 of them is a whole UUID."""

    digits: str

    @property
    def whole(self) -> uuid.UUID | None:
        return uuid.UUID(self.digits) if len(self.digits) == 32 else None

    def matches(self, episode_id: uuid.UUID) -> bool:
        return episode_id.hex.startswith(self.digits)


def unknown(ref: str) -> NotFoundError:
    return NotFoundError(
        "episode", ref, f"give its UUID, a unique UUID prefix of at least {MIN_PREFIX} hex "
        "digits, or TASK/INDEX (see `raiden status`)",
    )  # fmt: skip


def ambiguous(ref: str, labels: Iterable[str]) -> UserError:
    return UserError(f"episode prefix {ref!r} is ambiguous ({', '.join(labels)}): give more digits")


def parse(ref: str) -> TaskIndex | IdPrefix:
    """The reference, or `unknown(ref)` when it can name no episode."""
    text = ref.strip()
    match = _TASK_INDEX.fullmatch(text)
    if match:
        return TaskIndex(match["task"], int(match["index"]))
    digits = text.lower().replace("-", "")
    if MIN_PREFIX <= len(digits) <= 32 and _HEX.fullmatch(digits):
        return IdPrefix(digits)
    raise unknown(ref)
