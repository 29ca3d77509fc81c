"""`raiden discard EPISODE`: take an episode out of everything that follows recording. Its
files stay where they are (nothing is deleted); the state machine's `recorded -> discarded`
(or `incomplete -> discarded`) keeps it out of processing (claims take only recorded
episodes) and out of dataset releases, and its task/index is free for a new take."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from raiden_platform import episode_ref
from raiden_platform.cli.output import info
from raiden_platform.cli.state import CliState
from raiden_platform.db import episodes
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState, RecordingState
from raiden_platform.errors import UserError

IN_PROGRESS = frozenset({ProcessingState.QUEUED, ProcessingState.CONVERTING,
                         ProcessingState.CONVERTED, ProcessingState.VALIDATED})  # fmt: skip


def discard_command(
    ctx: typer.Context,
    episode: Annotated[str, typer.Argument(metavar="EPISODE", help=episode_ref.HELP)],
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation.")] = False,
) -> None:
    """Discard an episode: its files are kept, it is never processed or released again, and
    its task/index can be recorded anew. It cannot be undone."""
    cli: CliState = ctx.obj
    with session_scope(cli.sessions()) as session:
        found = episodes.resolve_episode(session, episode)
        label = f"{found.task.name}/{found.episode_index:04d}"
        if found.recording_state is RecordingState.DISCARDED:
            info(f"episode {found.id} ({label}) is already discarded")
            return
        if found.processing_state in IN_PROGRESS and found.claimed_by:
            state = found.processing_state.value
            raise UserError(f"episode {label} is being processed by {found.claimed_by} "
                            f"({state}): discard it when that ends")  # fmt: skip
        if not yes:
            if not sys.stdin.isatty():
                raise UserError(f"discarding {label} cannot be undone: confirm with --yes")
            typer.confirm(f"discard {label} ({found.id})? It cannot be undone", abort=True)
        before = found.recording_state
        episodes.set_recording_state(session, found.id, RecordingState.DISCARDED)
        info(f"episode {found.id} ({label}): {before.value} -> discarded; files kept in "
             f"{cli.settings.data_dir / found.raw_path}")  # fmt: skip


def register(app: typer.Typer) -> None:
    app.command("discard")(discard_command)
