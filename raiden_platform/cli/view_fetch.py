"""`raiden view` on a machine whose data dir lacks the processed files (a lab's reviewer's
laptop, a worker's cleaned scratch dir): fetch them from the object store into a scratch dir,
under the keys `episode_files` recorded at upload."""

from __future__ import annotations

import uuid
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from sqlalchemy.orm import Session

from raiden_platform.cli.output import stderr
from raiden_platform.db import files
from raiden_platform.db.states import FileKind
from raiden_platform.errors import NotFoundError
from raiden_platform.settings import Settings
from raiden_platform.storage import check_key
from raiden_platform.storage.configured import store_for


def stored_keys(session: Session, episode_id: uuid.UUID) -> dict[str, str]:
    """relative path -> object key of every uploaded processed file of the episode."""
    rows = files.files_of(session, episode_id, FileKind.PROCESSED)
    return {row.relative_path: row.s3_key for row in rows if row.s3_key}


def fetch_processed(settings: Settings, keys: dict[str, str], label: str, into: Path) -> Path:
    """Download the files into `into` (checked by the store against their SHA-256); a path
    that is not a plain relative one is refused, as in the store itself."""
    if not keys:
        raise NotFoundError("processed episode", label, "its files are not in the data dir "
                            "nor in the object store; process it again")  # fmt: skip
    store = store_for(settings)
    columns = (TextColumn(f"fetching {label}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, console=stderr, transient=True) as progress:
        bar = progress.add_task("fetch", total=len(keys))
        for relative_path, key in sorted(keys.items()):
            store.get_file(check_key(key), into / check_key(relative_path))
            progress.advance(bar)
    return into
