"""`raiden process`: run the processing flow once, in this process, for given episodes or for
every pending one, with progress bars. For people and scripts that do not run `raiden serve`.

The database is asked first: with nothing to do, no Prefect API is started or called (well
under a second). Exit 0 when every episode it names (or, with --pending, took) is uploaded
when it ends, already or now; 1 otherwise: one failed, or was left as it is (a pending
verdict, an incomplete recording), each with its reason."""

from __future__ import annotations

import time
import uuid
from datetime import datetime
from typing import Annotated

import typer

from raiden_platform.cli.output import info
from raiden_platform.cli.processing_view import (
    console_detail,
    describe_api,
    episodes,
    prepare_prefect_environment,
    print_outcome,
    progress_bars,
    require_reachable_api,
)
from raiden_platform.cli.state import CliState
from raiden_platform.db import episodes as episode_rows
from raiden_platform.db import processing
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState
from raiden_platform.db.types import utcnow
from raiden_platform.errors import UserError


def _resolve(cli: CliState, refs: list[str]) -> list[uuid.UUID]:
    with session_scope(cli.sessions()) as session:
        return list(dict.fromkeys(episode_rows.resolve_episode(session, ref).id for ref in refs))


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
    API when none is set (only when there is something to do). Exit code 0 when every
    episode is uploaded at the end (already, or now); 1 when one failed or was left as it
    is (not a successful, complete recording), with the reason."""
    cli: CliState = ctx.obj
    if bool(refs) == pending:
        raise UserError("give episodes to process, or --pending (not both)")
    if reconvert and pending:
        raise UserError("--reconvert needs episodes (a sweep takes only what is not done)")
    sessions = cli.sessions()
    targets = _resolve(cli, refs or [])
    ttl = cli.settings.claim_ttl_s
    from raiden_platform.conversion.pipeline import CONVERTER_VERSION  # (heavy: only here)

    with session_scope(sessions) as session:  # what a claim would take, before any Prefect
        if pending:
            work = processing.any_ready(session, stale_after_s=ttl,
                                        converter_version=CONVERTER_VERSION)  # fmt: skip
            left = {}
        else:
            left = processing.not_ready(session, targets, stale_after_s=ttl,
                                        converter_version=CONVERTER_VERSION,
                                        force=reconvert)  # fmt: skip
            work = len(left) < len(targets)
    if pending and not work:
        info("nothing to do: no episode is ready")
        return
    started = time.perf_counter()
    if work:
        since = _run_flows(ctx, targets if not pending else None, left, reconvert, limit)
    if pending:
        with session_scope(sessions) as session:
            targets = processing.episodes_run_since(session, since)
        if not targets:  # ready a moment ago: another sweep holds the lab's sweep slot
            info("nothing processed: another sweep is running (the lab's one "
                 "`raiden-sweep` slot was taken), or took the ready episodes first; "
                 "see the Prefect UI")  # fmt: skip
            raise typer.Exit(1)
    print_outcome(sessions, targets)
    for episode_id, reason in left.items():
        info(f"{str(episode_id)[:8]}: left as it is: {reason}")
    with session_scope(sessions) as session:
        states = [session.get_one(Episode, e).processing_state for e in targets]
    done = sum(state is ProcessingState.UPLOADED for state in states)
    took = f" in {time.perf_counter() - started:.1f} s" if work else ""
    said = f"{done} of {episodes(len(targets))} uploaded{took}"
    info(said if work else f"nothing to process: {said}")
    if done < len(targets):
        raise typer.Exit(1)


def _run_flows(
    ctx: typer.Context,
    targets: list[uuid.UUID] | None,
    left: dict[uuid.UUID, str],
    reconvert: bool,
    limit: int | None,
) -> datetime:
    """The flows, in this process: one `process-episode` per ready target, or one sweep.
    Returns when they started."""
    cli: CliState = ctx.obj
    require_reachable_api()
    prepare_prefect_environment(cli.config_file, quiet_console=not console_detail(ctx))
    since = utcnow()
    ready = [e for e in targets or [] if e not in left]
    info(f"processing {episodes(len(ready)) if targets is not None else 'pending episodes'} "
         f"with {describe_api()}")  # fmt: skip
    from flows.process_episode import process_episode
    from flows.states import state_result
    from flows.sweep import sweep

    with progress_bars():
        if targets is None:
            sweep(limit=limit)
            return since
        for episode_id in ready:
            state = process_episode(str(episode_id), reconvert=reconvert, return_state=True)
            result = state_result(state, raise_on_failure=False) if state.is_completed() else None
            if isinstance(result, dict) and result.get("outcome") == "skipped":
                left[episode_id] = result["reason"]  # taken by someone else in between
    return since


def register(app: typer.Typer) -> None:
    app.command("process")(process_command)
