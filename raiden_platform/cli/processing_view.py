"""What `raiden process` and `raiden demo` share: the Prefect environment of a command that
runs the flows in this process, the Rich progress they draw, and the table they end with."""

from __future__ import annotations

import os
import threading
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from rich.progress import (
    BarColumn,
    Progress,
    TaskID,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
)
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.cli.output import info, stderr, stdout, table
from raiden_platform.db import status
from raiden_platform.db.engine import session_scope


def prefect_api_url() -> str | None:
    """The Prefect API this process would use (None: Prefect starts a temporary one)."""
    if os.environ.get("PREFECT_API_URL"):
        return os.environ["PREFECT_API_URL"]
    from prefect.settings import get_current_settings

    return get_current_settings().api.url


def prepare_prefect_environment(config_file: Path | None, *, quiet_console: bool) -> None:
    """Before Prefect is imported: flows (and their worker processes) read the same settings
    file; `raiden_platform` log lines go to the run logs; in a terminal command, Prefect's
    own console lines are limited to warnings (the progress bars say the rest)."""
    if config_file is not None:
        os.environ["RAIDEN_CONFIG_FILE"] = str(config_file.absolute())
    os.environ.setdefault("PREFECT_LOGGING_EXTRA_LOGGERS", "raiden_platform")
    os.environ.setdefault("PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW", "ignore")
    # A temporary API's telemetry cannot reach the internet from a lab's network: no noise.
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    # A temporary API on a new database migrates it first: ~20 s on a quiet 2-core machine,
    # which is Prefect's whole default wait (the demo timed out on a busy one).
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
    if quiet_console:
        os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "WARNING")


def describe_api() -> str:
    url = prefect_api_url()
    if url is None:
        return "a temporary Prefect API in this process (no PREFECT_API_URL; ~15 s to start)"
    return f"the Prefect API at {url}"


class RichProgress:
    """A `flows.progress.ProgressSink` drawing one bar per episode (frames while converting,
    bytes while uploading). Called from the flows' worker threads."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self._tasks: dict[str, TaskID] = {}
        self._frames: dict[str, dict[str, int]] = {}
        self._lock = threading.Lock()

    def _task(self, label: str) -> TaskID:
        with self._lock:
            if label not in self._tasks:
                self._tasks[label] = self.progress.add_task(f"{label} queued", total=None)
            return self._tasks[label]

    def episode_started(self, label: str, expected_frames: dict[str, int]) -> None:
        self._frames[label] = dict.fromkeys(expected_frames, 0)
        total = sum(expected_frames.values()) or None
        self.progress.update(self._task(label), total=total, completed=0)

    def frames_done(self, label: str, camera: str, done: int) -> None:
        frames = self._frames.setdefault(label, {})
        frames[camera] = done
        self.progress.update(self._task(label), completed=sum(frames.values()))

    def stage(self, label: str, stage: str) -> None:
        self.progress.update(self._task(label), description=f"{label} {stage}")

    def bytes_sent(self, label: str, done: int, total: int) -> None:
        self.progress.update(self._task(label), total=total, completed=done)

    def episode_finished(self, label: str, outcome: str, detail: str) -> None:
        task = self._task(label)
        total = self.progress.tasks[task].total or 1
        self.progress.update(task, description=f"{label} {outcome}", total=total,
                             completed=total)  # fmt: skip


@contextmanager
def progress_bars() -> Iterator[RichProgress]:
    """Bars on stderr while the flows run, with the flows' progress sink pointing at them."""
    from flows.progress import PROGRESS

    columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
               TimeElapsedColumn())  # fmt: skip
    with Progress(*columns, console=stderr, transient=False) as bars:
        sink = RichProgress(bars)
        token = PROGRESS.set(sink)
        try:
            yield sink
        finally:
            PROGRESS.reset(token)


def print_outcome(sessions: sessionmaker[Session], episode_ids: Sequence[uuid.UUID]) -> None:
    """The status row of each episode, then where each one is stored, or why it is not."""
    with session_scope(sessions) as session:
        rows = status.status_of(session, episode_ids)
    headers = ["episode", "task/index", "state", "frames", "failed checks"]
    body = [[str(r.episode_id)[:8], f"{r.task}/{r.episode_index:04d}", r.processing_state,
             r.frames, r.failed_checks] for r in rows]  # fmt: skip
    stdout.print(table(None, headers, body))
    for row in rows:
        if row.processing_error or row.s3_uri:
            info(f"{row.task}/{row.episode_index:04d}: {row.processing_error or row.s3_uri}")
