"""`raiden status`: what happened to each episode, and a per-task summary.

It imports the database code it uses when it runs, and reads the views and tables through
light handles: no table is built, no class mapped (tests/cli/test_lazy_imports.py)."""

# No `from __future__ import annotations`: Typer would compile and evaluate each parameter's
# annotation string every time it builds the command (a couple of milliseconds a run).

from typing import TYPE_CHECKING, Annotated, Any

import typer

from raiden_platform.cli import output
from raiden_platform.cli.output import info, print_json, table, when
from raiden_platform.cli.state import CliState
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.errors import UNKNOWN_TASK_HINT, NotFoundError, UserError

if TYPE_CHECKING:
    from raiden_platform.db import status


def _parse_state(value: str | None) -> ProcessingState | RecordingState | None:
    from raiden_platform.db import status

    if value is None:
        return None
    try:
        return status.parse_state(value)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def status_command(
    ctx: typer.Context,
    task: Annotated[str | None, typer.Option("--task", "-t", help="Only this task.")] = None,
    verdict: Annotated[Verdict | None, typer.Option("--verdict", help="Only this verdict.")] = None,
    state: Annotated[
        str | None,
        typer.Option(
            "--state",
            "-s",
            help="Only this processing state (none, queued, converting, converted, validated, "
            "uploaded, failed) or recording state (recording, recorded, incomplete, discarded).",
        ),
    ] = None,
    limit: Annotated[
        int | None, typer.Option("--limit", "-n", min=1, help="Newest N episodes (default 20).")
    ] = None,
    show_all: Annotated[bool, typer.Option("--all", help="Every matching episode.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
) -> None:
    """Show the newest episodes and a per-task summary."""
    from raiden_platform.db import status

    cli: CliState = ctx.obj
    if show_all and limit is not None:
        raise UserError("give -n N or --all, not both")
    filt = status.StatusFilter(task=task, verdict=verdict, state=_parse_state(state))
    with session_scope(cli.sessions()) as session:
        rows = status.list_status(session, filt, limit=None if show_all else limit or 20)
        summaries = status.task_summaries(session, task)
        if task is not None and not summaries:  # an unknown task: an error, not empty tables
            raise NotFoundError("task", task, UNKNOWN_TASK_HINT)
        # With only a task filter, the summary already holds the count.
        if verdict is None and state is None:
            total = sum(summary.episodes for summary in summaries)
        else:
            total = status.count_status(session, filt)
    if as_json:
        print_json(
            {
                "total": total,
                "episodes": [row.to_json() for row in rows],
                "tasks": [summary.to_json() for summary in summaries],
            }
        )
        return
    if total == 0:
        info("no episodes match" if task or verdict or state else "no episodes recorded yet")
    else:
        headers, cells = fit_columns([_row(r) for r in rows], output.stdout.width)
        output.stdout.print(table(f"Episodes: newest {len(rows)} of {total}", headers, cells))
    if summaries:
        summary = table(
            "Tasks",
            SUMMARY_COLUMNS,
            [
                (
                    s.task,
                    s.episodes,
                    s.success,
                    s.failure,
                    s.pending,
                    s.incomplete_or_discarded,
                    s.unprocessed,
                    s.in_progress,
                    s.uploaded,
                    s.failed,
                )
                for s in summaries
            ],
            wrap={"task"},  # in a narrow terminal the name folds; counts are never cut
        )
        output.stdout.print(summary)
        # Printed apart, so it wraps between words at any width.
        output.stdout.print(output.literal(SUMMARY_CAPTION), soft_wrap=False, style="dim")


EPISODE_COLUMNS = [
    "episode", "task/index", "teacher", "verdict", "state", "frames", "fails", "started (UTC)",
    "error",
]  # fmt: skip
#: Identity columns are never cut; these go first, in this order, when the terminal is narrow.
DROPPED_FIRST = ["started (UTC)", "frames", "teacher", "fails"]
ERROR_WIDTH = (16, 60)  # the error column: at least, and shortened to at most


def _row(r: "status.EpisodeStatus") -> dict[str, Any]:
    return {
        "episode": str(r.episode_id)[:8],
        "task/index": f"{r.task}/{r.episode_index:04d}",
        "teacher": r.teacher,
        "verdict": r.verdict,
        "state": _state(r),
        "frames": r.frames,
        "fails": r.failed_checks,
        "started (UTC)": when(r.started_at or r.created_at, seconds=False),
        "error": shorten(r.processing_error, ERROR_WIDTH[1]),
    }


def shorten(text: str | None, limit: int) -> str | None:
    """One line of at most `limit` characters, the reason first: `path/to/file: detail: reason`
    becomes `file: reason` (`raiden show` has the whole text)."""
    if not text:
        return None
    line = " ".join(text.split())
    parts = line.split(": ")
    if len(parts) > 2 and "/" in parts[0]:
        line = f"{parts[0].rsplit('/', 1)[-1]}: {parts[-1]}"
    return line if len(line) <= limit else line[: limit - 1].rstrip() + "…"


def fit_columns(rows: list[dict[str, Any]], width: int) -> tuple[list[str], list[list[Any]]]:
    """The columns that fit `width`: identity columns whole, the error column (which wraps)
    at its minimum, and optional columns dropped in DROPPED_FIRST order until the rest fit."""
    headers = [h for h in EPISODE_COLUMNS if h != "error" or any(r["error"] for r in rows)]

    def needed(header: str) -> int:
        if header == "error":
            return ERROR_WIDTH[0] + 2
        return max(len(header), *(len("-" if r[header] is None else str(r[header]))
                                  for r in rows)) + 2  # fmt: skip

    for optional in [None, *DROPPED_FIRST]:
        if optional is not None:
            headers.remove(optional)
        if sum(needed(h) for h in headers) + len(headers) + 1 <= width:
            break
    return headers, [[r[h] for h in headers] for r in rows]


def _state(row: "status.EpisodeStatus") -> str:
    """One column for both machines: processing only ever starts on recorded episodes."""
    if row.recording_state != RecordingState.RECORDED:
        return row.recording_state
    if row.processing_state == ProcessingState.NONE:
        return "recorded"
    return row.processing_state


SUMMARY_COLUMNS = ["task", "all", "ok", "fail", "pend", "incompl", "todo", "busy", "up", "err"]
SUMMARY_CAPTION = (
    "verdicts: ok = success, fail = failure, pend = pending; incompl = incomplete or "
    "discarded; processing: todo = not started, busy = queued..validated, up = uploaded, "
    "err = failed"
)


def register(app: typer.Typer) -> None:
    app.command("status")(status_command)
