"""What `raiden process` and `raiden demo` share: the Prefect environment of a command that
runs the flows in this process, the Rich progress they draw, and the table they end with."""

from __future__ import annotations

import os
import re
import threading
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    Progress,
    TaskID,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
)
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import prefect_api
from raiden_platform.cli.output import info, stderr, stdout, table
from raiden_platform.db import status
from raiden_platform.db.engine import session_scope


def prefect_api_url() -> str | None:
    """The Prefect API this process would use (None: Prefect starts a temporary one)."""
    return prefect_api.configured_url()


def require_reachable_api(wait_s: float = 0.0) -> None:
    """With a Prefect API configured, one line (PrefectUnavailableError) unless it answers,
    waiting up to `wait_s` for one that is starting. Without one, nothing to check."""
    url = prefect_api_url()
    if url is not None:
        prefect_api.wait_until_up(url, wait_s, on_wait=info)


def console_detail(ctx: typer.Context) -> bool:
    """`raiden -v` or `--debug`: Prefect's own console lines (tracebacks included) are shown."""
    params = ctx.find_root().params
    return bool(params.get("verbose") or params.get("debug"))


def prepare_prefect_environment(config_file: Path | None, *, quiet_console: bool) -> None:
    """Before Prefect is imported: flows (and their worker processes) read the same settings
    file; `raiden_platform` log lines go to the run logs; in a terminal command, Prefect's
    own console lines are hidden (the progress bars and one line per episode say what
    happened; the run logs keep every traceback), unless `-v`/`--debug`."""
    if config_file is not None:
        os.environ["RAIDEN_CONFIG_FILE"] = str(config_file.absolute())
    prefect_api.quiet_prefect_client()
    os.environ.setdefault("PREFECT_LOGGING_EXTRA_LOGGERS", "raiden_platform")
    os.environ.setdefault("PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW", "ignore")
    # A temporary API's telemetry cannot reach the internet from a lab's network: no noise.
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    # A temporary API on a new database migrates it first: ~20 s on a quiet 2-core machine,
    # which is Prefect's whole default wait (the demo timed out on a busy one).
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
    os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL",
                          "CRITICAL" if quiet_console else "INFO")  # fmt: skip


def describe_api() -> str:
    url = prefect_api_url()
    if url is None:
        return (
            "a temporary Prefect API in this process (no PREFECT_API_URL; ~15 s to start; "
            f"its runs are kept in {temporary_api_database()})"
        )
    return f"the Prefect API at {url}"


def temporary_api_database() -> str:
    """Where a temporary API keeps its runs: Prefect's server database, by default
    $PREFECT_HOME/prefect.db (~/.prefect/prefect.db), which `prefect server start` on the same
    PREFECT_HOME also shows."""
    from prefect.settings import get_current_settings

    settings = get_current_settings()
    url = settings.server.database.connection_url
    if url is None:
        return str(settings.home / "prefect.db")
    shown = url.get_secret_value() if hasattr(url, "get_secret_value") else str(url)
    return shown.split("///", 1)[-1] if shown.startswith("sqlite") else "its server database"


def episodes(count: int) -> str:
    return f"{count} episode{'' if count == 1 else 's'}"


_URL = re.compile(r"\b[a-z][a-z0-9+.-]*://[^\s'\"<>]+", re.I)
_LONG_ID = re.compile(r"(?i)\b(upload_?id|x-amz-[a-z-]+|signature|credential)=([^&\s'\"]{12,})")


def short(message: str, limit: int = 240) -> str:
    """A one-line message with its long values shortened: a URL keeps its scheme, host and
    path, not its query (presigned signatures, upload ids); an upload id its first 8
    characters. The whole stays under `limit` characters; the run logs keep it in full."""
    text = " ".join(_LONG_ID.sub(lambda m: f"{m.group(1)}={m.group(2)[:8]}…", message).split())
    text = _URL.sub(lambda m: m.group(0).split("?", 1)[0] + ("?…" if "?" in m.group(0) else ""),
                    text)  # fmt: skip
    return text if len(text) <= limit else text[: limit - 1] + "…"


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
            label = f"{row.task}/{row.episode_index:04d}: "
            # An error is shortened so that the whole line stays within 240 characters.
            where = short(row.processing_error, 240 - len(label)) if row.processing_error else None
            info(label + (where or str(row.s3_uri)))
