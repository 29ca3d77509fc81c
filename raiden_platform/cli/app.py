"""The `raiden` application: global options, logging, and the one error boundary."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.logging import RichHandler
from typer.core import TyperGroup

from raiden_platform import __version__
from raiden_platform.cli import (
    calibrate_command,
    catalog_commands,
    convert_command,
    dataset_commands,
    db_commands,
    demo_command,
    devices_commands,
    process_command,
    record_commands,
    serve_command,
    status_commands,
    view_command,
    web_command,
)
from raiden_platform.cli.output import error_line, stderr
from raiden_platform.cli.state import CliState
from raiden_platform.errors import RaidenError, UserError

USER_ERROR_EXIT = 2
FAILURE_EXIT = 1


class RaidenGroup(TyperGroup):
    """Turns raiden errors into one line on stderr and an exit code, never a traceback
    (unless --debug). Bugs are not caught here: they keep their traceback."""

    def invoke(self, ctx: typer.Context) -> Any:  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except RaidenError as exc:
            state = ctx.obj if isinstance(ctx.obj, CliState) else None
            if state is not None and state.debug:
                raise
            if isinstance(exc, UserError):
                error_line(str(exc))
                raise typer.Exit(USER_ERROR_EXIT) from None
            error_line(f"{exc} (rerun with --debug for details)")
            raise typer.Exit(FAILURE_EXIT) from None


app = typer.Typer(
    cls=RaidenGroup,
    name="raiden",
    help="Record, convert, validate and upload robot demonstrations.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
)
app.add_typer(db_commands.app, name="db")
app.add_typer(catalog_commands.task_app, name="task")
app.add_typer(catalog_commands.teacher_app, name="teacher")
status_commands.register(app)
convert_command.register(app)
devices_commands.register(app)
record_commands.register(app)
demo_command.register(app)
process_command.register(app)
serve_command.register(app)
web_command.register(app)
view_command.register(app)
dataset_commands.register(app)
calibrate_command.register(app)


def _setup_logging(level: str) -> None:
    handler = RichHandler(console=stderr, show_path=False, rich_tracebacks=False)
    root = logging.getLogger("raiden_platform")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"raiden-platform {__version__}")
        raise typer.Exit()


@app.callback()
def main_callback(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="TOML settings file (default: $RAIDEN_CONFIG_FILE, ./raiden.toml)",
        ),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log at DEBUG level.")] = False,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show full tracebacks instead of one-line errors.")
    ] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """raiden-platform: record demonstrations on a rig, process them into training data, and
    track every episode in SQL.

    Settings come from RAIDEN_* environment variables and an optional TOML
    file; see docs/settings.md.
    """
    state = CliState(config_file=config, debug=debug)
    ctx.obj = state
    ctx.call_on_close(state.close)
    level = "DEBUG" if verbose else state.settings.log_level.upper()
    _setup_logging(level)


def main() -> None:
    app()
