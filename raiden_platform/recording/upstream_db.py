"""Reading the upstream toolkit's JSON database (upstream-spec §4): one pysonDB v1 file per
collection, `{"data": [record, ...]}`, under `~/.config/raiden/db/`.

Only what an import needs: per episode directory, the demonstration's verdict (`status`),
its teacher's name and its task's instruction. A demonstration is found by its
`raw_data_path`, which upstream stores as given (usually cwd-relative, `data/raw/task/0003`):
matched on its last two parts, task and index. Upstream keeps the row of an episode whose
directory it wiped and reused (§2.7), so of several rows the newest counts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

from raiden_platform.db.states import Verdict
from raiden_platform.errors import UserError

COLLECTIONS = ("demonstrations", "teachers", "tasks")
_VERDICTS = {"success": Verdict.SUCCESS, "failure": Verdict.FAILURE, "pending": Verdict.PENDING}


@dataclass(frozen=True, slots=True)
class UpstreamRecord:
    verdict: Verdict
    teacher: str | None
    instruction: str | None


def _records(path: Path) -> list[dict[str, Any]]:
    try:
        content = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise UserError(f"{path}: missing (an upstream database directory has "
                        f"{', '.join(c + '.json' for c in COLLECTIONS)})") from None  # fmt: skip
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: not a readable pysonDB file ({exc})") from None
    data = content.get("data") if isinstance(content, dict) else None
    if isinstance(data, dict):  # some pysonDB versions key records by id
        data = [{"id": key, **value} for key, value in data.items() if isinstance(value, dict)]
    if not isinstance(data, list):
        raise UserError(f'{path}: no "data" list of records (pysonDB v1 layout expected)')
    return [row for row in data if isinstance(row, dict)]


class UpstreamDatabase:
    def __init__(self, directory: Path) -> None:
        directory = directory.parent if directory.suffix == ".json" else directory
        self.directory = directory
        self.teachers = {str(r.get("id")): str(r.get("name", "")) for r in
                         _records(directory / "teachers.json")}  # fmt: skip
        self.tasks = {str(r.get("id")): r for r in _records(directory / "tasks.json")}
        self._by_place: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for row in _records(directory / "demonstrations.json"):
            parts = PurePath(str(row.get("raw_data_path", ""))).parts
            if len(parts) >= 2:
                self._by_place.setdefault((parts[-2], parts[-1]), []).append(row)

    def lookup(self, task: str, index: int) -> UpstreamRecord | None:
        rows = self._by_place.get((task, f"{index:04d}"), [])
        rows = [r for r in rows
                if self.tasks.get(str(r.get("task_id")), {}).get("name", task) == task]  # fmt: skip
        if not rows:
            return None
        row = max(rows, key=lambda r: str(r.get("updated_at") or r.get("created_at") or ""))
        task_row = self.tasks.get(str(row.get("task_id")), {})
        instruction = task_row.get("instruction")
        return UpstreamRecord(
            verdict=_VERDICTS.get(str(row.get("status", "pending")), Verdict.PENDING),
            teacher=self.teachers.get(str(row.get("teacher_id"))) or None,
            instruction=str(instruction) if instruction else None,
        )
