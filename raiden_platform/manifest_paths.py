"""The one rule for a path a manifest lists (and for an object key, which is made of such
paths): relative, '/'-separated, no '', '.' or '..' segments, no backslash, no control
character. The storage layer refuses to upload or download such a path, and validation
fails a manifest that lists one, so a manifest can never aim outside its episode."""

from __future__ import annotations

import re

_CONTROL_CHARS = re.compile(r"[\x00-\x1f\x7f]")


def path_problem(path: str) -> str | None:
    """Why `path` is not a safe relative path inside an episode, or None if it is one."""
    if not path:
        return "it is empty"
    if "\\" in path:
        return "it contains a backslash"
    if _CONTROL_CHARS.search(path):
        return "it contains a control character"
    if path.startswith("/"):
        return "it is absolute"
    segments = path.split("/")
    if ".." in segments:
        return "it contains '..'"
    if "." in segments or "" in segments:
        return "it has an empty or '.' segment"
    return None
