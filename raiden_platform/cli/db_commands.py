"""`raiden db`: create and migrate the metadata database."""

from __future__ import annotations

from typing import Annotated

import typer

from raiden_platform.cli.output import info
from raiden_platform.cli.state import CliState
from raiden_platform.db import migrate
from raiden_platform.db.engine import describe
from raiden_platform.errors import UserError

app = typer.Typer(help="Create, inspect and migrate the metadata database.", no_args_is_help=True)


@app.command("upgrade")
def upgrade(
    ctx: typer.Context,
    revision: Annotated[str, typer.Argument(help="Target revision.")] = "head",
) -> None:
    """Create the database or bring it up to the latest schema (safe to repeat)."""
    state: CliState = ctx.obj
    engine = state.engine(create=True)
    before = migrate.current_revision(engine)
    migrate.upgrade(engine, revision)
    after = migrate.current_revision(engine)
    if before == after:
        info(f"database {describe(engine)} is already at {after}")
    else:
        info(f"database {describe(engine)} upgraded: {before or 'empty'} -> {after}")


@app.command("current")
def current(ctx: typer.Context) -> None:
    """Show the database's schema revision and whether it is up to date."""
    state: CliState = ctx.obj
    engine = state.engine()
    revision = migrate.current_revision(engine)
    head = migrate.head_revision()
    status = "up to date" if revision == head else "behind: run `raiden db upgrade`"
    if revision is None:
        status = "no schema: run `raiden db upgrade`"
    info(f"database {describe(engine)}: revision {revision or '-'} (latest {head}, {status})")


# A relative revision (`-1`, `-2`) starts with a dash: without this, Click reads it as an
# unknown option ("No such option: -1"), although the help and the README show that form.
@app.command("downgrade", context_settings={"ignore_unknown_options": True})
def downgrade(
    ctx: typer.Context,
    revision: Annotated[
        str, typer.Argument(help="Target revision: -1 (one back), -2, base, or a revision id.")
    ],
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation.")] = False,
) -> None:
    """Migrate the schema back to REVISION. Dropped tables lose their rows."""
    state: CliState = ctx.obj
    engine = state.engine()
    if not yes:
        if not typer.get_text_stream("stdin").isatty():
            raise UserError("downgrade can drop data: confirm with --yes")
        typer.confirm(f"Downgrade {describe(engine)} to {revision}? Data may be lost", abort=True)
    before = migrate.current_revision(engine)
    migrate.downgrade(engine, revision)
    info(
        f"database {describe(engine)} downgraded: {before} -> "
        f"{migrate.current_revision(engine) or 'empty'}"
    )
