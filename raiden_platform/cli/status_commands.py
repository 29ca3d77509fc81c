"""`raiden status` and `raiden label`: what happened to each episode, and the verdict."""

from __future__ import annotations

from typing import Annotated

import typer

from raiden_platform.cli.output import info, print_json, stdout, table, when
from raiden_platform.cli.state import CliState
from raiden_platform.db import catalog, episodes, reviews, status
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.errors import UserError


def _parse_state(value: str | None) -> ProcessingState | RecordingState | None:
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
    limit: Annotated[int, typer.Option("--limit", "-n", min=1, help="Newest N episodes.")] = 20,
    show_all: Annotated[bool, typer.Option("--all", help="Every matching episode.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
) -> None:
    """Show the newest episodes and a per-task summary."""
    cli: CliState = ctx.obj
    filt = status.StatusFilter(task=task, verdict=verdict, state=_parse_state(state))
    with session_scope(cli.sessions()) as session:
        if task is not None:
            catalog.get_task(session, task)  # an unknown task is an error, not an empty table
        rows = status.list_status(session, filt, limit=None if show_all else limit)
        summaries = status.task_summaries(session, task)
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
        stdout.print(
            table(
                f"Episodes: newest {len(rows)} of {total}",
                EPISODE_COLUMNS,
                [
                    (
                        str(r.episode_id)[:8],
                        f"{r.task}/{r.episode_index:04d}",
                        r.teacher,
                        r.verdict,
                        _state(r),
                        r.frames,
                        r.failed_checks,
                        when(r.started_at or r.created_at, seconds=False),
                    )
                    for r in rows
                ],
            )
        )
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
        )
        summary.caption = SUMMARY_CAPTION
        summary.caption_justify = "left"
        stdout.print(summary)


EPISODE_COLUMNS = [
    "episode", "task/index", "teacher", "verdict", "state", "frames", "fails", "started (UTC)",
]  # fmt: skip


def _state(row: status.EpisodeStatus) -> str:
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


def label_command(
    ctx: typer.Context,
    episode: Annotated[
        str, typer.Argument(help="Episode UUID, a unique UUID prefix, or TASK/INDEX.")
    ],
    verdict: Annotated[Verdict, typer.Argument(help="The new verdict.")],
) -> None:
    """Set an episode's verdict (success, failure or pending)."""
    cli: CliState = ctx.obj
    with session_scope(cli.sessions()) as session:
        found = episodes.resolve_episode(session, episode)
        before = found.verdict
        # Through the review history, so a verdict changed here is audited like one in the web.
        reviews.review(session, found.id, reviews.ReviewChange(verdict=verdict),
                       reviewer=cli.settings.reviewer)  # fmt: skip
        info(
            f"episode {found.id} ({found.task.name}/{found.episode_index:04d}): "
            f"verdict {before.value} -> {verdict.value}"
        )
        announce = (
            verdict is Verdict.SUCCESS
            and before is not Verdict.SUCCESS
            and (found.recording_state is RecordingState.RECORDED)
        )
        episode_key = (found.id, found.task.name, found.episode_index, found.rig.name)
    if announce:  # as a commit does: `raiden serve` processes it now, not at the next sweep
        from raiden_platform.recording.after_commit import announce_recorded

        announce_recorded(*episode_key)


def register(app: typer.Typer) -> None:
    app.command("status")(status_command)
    app.command("label")(label_command)
