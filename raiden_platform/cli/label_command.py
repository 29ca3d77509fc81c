"""`raiden label`: set an episode's verdict, through the review history.

It resolves the episode and writes the review on the Core tables (`db.lookup`,
`db.reviews`): no class mapped, and its one line printed without a Rich console
(tests/cli/test_lazy_imports.py)."""

# No `from __future__ import annotations`: Typer would compile and evaluate each parameter's
# annotation string every time it builds the command.

from typing import Annotated

import typer

from raiden_platform import episode_ref
from raiden_platform.cli.output import info
from raiden_platform.cli.state import CliState
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import RecordingState, Verdict


def label_command(
    ctx: typer.Context,
    episode: Annotated[str, typer.Argument(metavar="EPISODE", help=episode_ref.HELP)],
    verdict: Annotated[Verdict, typer.Argument(help="The new verdict.")],
) -> None:
    """Set an episode's verdict (success, failure or pending)."""
    from raiden_platform.db import lookup, reviews, states

    cli: CliState = ctx.obj
    with session_scope(cli.sessions()) as session:
        found = lookup.resolve(session, episode)
        states.check_verdict(found.recording_state, str(found.id))  # not a discarded one
        # Through the review history, so a verdict changed here is audited like one in the web.
        reviews.review(session, found.id, reviews.ReviewChange(verdict=verdict),
                       reviewer=cli.settings.reviewer)  # fmt: skip
        before = found.verdict.value
        info(f"episode {found.id} ({found.label}): verdict {before} -> {verdict.value}")
    announce = (
        verdict is Verdict.SUCCESS
        and found.verdict is not Verdict.SUCCESS
        and found.recording_state is RecordingState.RECORDED
    )
    if announce:  # as a commit does: `raiden serve` processes it now, not at the next sweep
        from raiden_platform.recording.after_commit import announce_recorded

        announce_recorded(found.id, found.task, found.episode_index, found.rig)


def register(app: typer.Typer) -> None:
    app.command("label")(label_command)
