"""`raiden process`: run the processing flow once, in this process, for given episodes or for
every pending one, with progress bars. For people and scripts that do not run `raiden serve`."""

from __future__ import annotations

import time
import uuid
from typing import Annotated

import typer

from raiden_platform.cli.output import info
from raiden_platform.cli.processing_view import (
    describe_api,
    prepare_prefect_environment,
    print_outcome,
    progress_bars,
)
from raiden_platform.cli.state import CliState
from raiden_platform.db import episodes, processing
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState
from raiden_platform.db.types import utcnow
from raiden_platform.errors import UserError


def _resolve(cli: CliState, refs: list[str]) -> list[uuid.UUID]:
    with session_scope(cli.sessions()) as session:
        return list(dict.fromkeys(episodes.resolve_episode(session, ref).id for ref in refs))


def process_command(
    ctx: typer.Context,
    refs: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="EPISODE", help="Episodes: UUID, unique UUID prefix, or task/index."
        ),
    ] = None,
    pending: Annotated[
        bool, typer.Option("--pending", help="Every episode that is ready (what a sweep takes).")
    ] = False,
    reconvert: Annotated[
        bool,
        typer.Option(
            "--reconvert", help="Convert again even if up to date (also uploaded or failed ones)."
        ),
    ] = False,
    limit: Annotated[
        int | None, typer.Option("--limit", "-n", min=1, help="With --pending: at most N.")
    ] = None,
) -> None:
    """Process episodes now: claim, convert, align, validate, upload, as `raiden serve` would.

    Runs the Prefect flow in this process against $PREFECT_API_URL, or a temporary Prefect
    API when none is set. Exit code 1 if any episode failed."""
    cli: CliState = ctx.obj
    if bool(refs) == pending:
        raise UserError("give episodes to process, or --pending (not both)")
    if reconvert and pending:
        raise UserError("--reconvert needs episodes (a sweep takes only what is not done)")
    sessions = cli.sessions()
    targets = _resolve(cli, refs or [])
    prepare_prefect_environment(cli.config_file, quiet_console=True)
    started = time.perf_counter()
    since = utcnow()
    info(f"processing {len(targets) if refs else 'pending'} episode(s) with {describe_api()}")
    from flows.process_episode import process_episode
    from flows.sweep import sweep

    skipped: list[str] = []
    with progress_bars():
        if pending:
            sweep(limit=limit)
        else:
            for episode_id in targets:
                state = process_episode(str(episode_id), reconvert=reconvert, return_state=True)
                result = state.result(raise_on_failure=False) if state.is_completed() else None
                if isinstance(result, dict) and result.get("outcome") == "skipped":
                    skipped.append(f"{str(episode_id)[:8]}: left as it is: {result['reason']}")
    if pending:
        with session_scope(sessions) as session:
            targets = processing.episodes_run_since(session, since)
    if not targets:
        info("nothing to do: no episode is ready")
        return
    print_outcome(sessions, targets)
    for line in skipped:
        info(line)
    with session_scope(sessions) as session:
        states = [session.get_one(Episode, e).processing_state for e in targets]
    done = sum(state is ProcessingState.UPLOADED for state in states)
    info(f"{done} of {len(targets)} episodes uploaded in {time.perf_counter() - started:.1f} s")
    if done < len(targets):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("process")(process_command)
