"""The `raiden` application: global options, logging, and the one error boundary.

Commands load lazily: `raiden status` imports the status module and what it needs, never
Prefect, OpenCV, the camera SDKs, Alembic or the recorder (tests/cli/test_lazy_imports.py).
`raiden --help` lists the commands from COMMANDS without importing any of them.
"""

# No `from __future__ import annotations`: Typer would compile and evaluate each parameter's
# annotation string every time it builds the command (a couple of milliseconds a run).

import importlib
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from typer._click.core import Command, Context
from typer._click.exceptions import ClickException, UsageError
from typer._click.formatting import HelpFormatter
from typer.core import TyperCommand, TyperGroup, TyperOption

from raiden_platform import __version__
from raiden_platform.errors import Interrupted, RaidenError, UserError

USER_ERROR_EXIT = 2
FAILURE_EXIT = 1
INTERRUPTED_EXIT = 130

#: Every command: the module that registers it (its `register(app)`, or for a sub-app the
#: attribute that is the Typer app) and the one line `raiden --help` shows for it.
COMMANDS: dict[str, tuple[str, str | None, str]] = {
    "status": ("raiden_platform.cli.status_commands", None,
               "The newest episodes (and why any failed) and a per-task summary."),
    "show": ("raiden_platform.cli.show_command", None,
             "One episode in full: fields, files, checks, runs, locations."),
    "label": ("raiden_platform.cli.label_command", None,
              "Set an episode's verdict (success, failure or pending)."),
    "discard": ("raiden_platform.cli.discard_command", None,
                "Discard an episode: files kept, never processed or released."),
    "task": ("raiden_platform.cli.catalog_commands", "task_app",
             "Add, list, rename, edit or remove tasks (what is demonstrated)."),
    "teacher": ("raiden_platform.cli.catalog_commands", "teacher_app",
                "Add, list, rename or remove teachers (who demonstrates)."),
    "record": ("raiden_platform.cli.record_commands", None,
               "Record episodes on the rig: interactive, or unattended with -n."),
    "recover": ("raiden_platform.cli.register_commands", None,
                "Keep what crashed episodes hold and move them to quarantine."),
    "register": ("raiden_platform.cli.register_commands", None,
                 "Register episodes saved while the DB was away, or upstream ones."),
    "convert": ("raiden_platform.cli.convert_command", None,
                "Convert and validate raw episodes here, files only (no database)."),
    "process": ("raiden_platform.cli.process_command", None,
                "Process episodes now: convert, validate, upload, record states."),
    "serve": ("raiden_platform.cli.serve_command", None,
              "Serve the flows: on each recorded episode, a sweep, reprocess."),
    "demo": ("raiden_platform.cli.demo_command", None,
             "Record on the simulated rig, process, show the status."),
    "devices": ("raiden_platform.cli.devices_commands", None,
                "The rig's arms, cameras and foot pedal, and whether each answers."),
    "teleop": ("raiden_platform.cli.devices_commands", None,
               "Mirror leaders onto followers, then report timing and tracking."),
    "web": ("raiden_platform.cli.web_command", None,
            "The review console in a browser: verdicts, notes, keep-ranges."),
    "view": ("raiden_platform.cli.view_command", None,
             "Open a processed episode in Rerun."),
    "dataset": ("raiden_platform.cli.dataset_commands", None,
                "Versioned dataset releases: build, list, export, verify."),
    "calibrate": ("raiden_platform.cli.calibrate_command", "app",
                  "Calibrate the cameras on a ChArUco board (record poses first)."),
    "db": ("raiden_platform.cli.db_commands", "app",
           "Create, inspect and migrate the metadata database."),
}  # fmt: skip


def _no_callback() -> None:
    """Keeps a one-command holder a group."""


def _load_module(module_name: str, wanted: str) -> dict[str, Command]:
    """The click commands a command module registers: only `wanted` of those its
    `register(app)` adds (Typer builds a command's parameters from its signature, a
    millisecond or two each), every command of a sub-app."""
    module = importlib.import_module(module_name)
    holder = typer.Typer(rich_markup_mode="rich")
    holder.callback()(_no_callback)
    subapps = {attr: name for name, (mod, attr, _) in COMMANDS.items()
               if mod == module_name and attr is not None}  # fmt: skip
    if subapps:
        for attr, name in subapps.items():
            holder.add_typer(getattr(module, attr), name=name)
    else:
        module.register(holder)
        holder.registered_commands = [c for c in holder.registered_commands if c.name == wanted]
    group = typer.main.get_command(holder)
    assert isinstance(group, TyperGroup)
    return dict(group.commands)


_option_type = TyperOption.display_type_rich


def _flag_type(self: TyperOption, ctx: Context) -> str | None:
    """Flags take no value: help shows no `<bool>` beside them (Typer's rich help does)."""
    return None if self.is_flag else _option_type(self, ctx)


TyperOption.display_type_rich = _flag_type  # type: ignore[method-assign]


def one_line(exc: ClickException) -> str:
    """A click usage error as one line, without pydantic's "Value error," prefix."""
    message = " ".join(exc.format_message().replace("Value error, ", "").split())
    ctx = getattr(exc, "ctx", None)
    if isinstance(exc, UsageError) and ctx is not None:
        message = (
            f"{message[:1].lower()}{message[1:].rstrip('.')} (see `{ctx.command_path} --help`)"
        )
    return message


class RaidenGroup(TyperGroup):
    """Loads commands when they are used; turns raiden errors and usage errors into one line
    on stderr and an exit code, never a traceback (unless --debug). Bugs are not caught
    here: they keep their traceback."""

    _listing = False

    def list_commands(self, ctx: Context) -> list[str]:
        return list(dict.fromkeys([*COMMANDS, *self.commands]))

    def get_command(self, ctx: Context, cmd_name: str) -> Command | None:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            module_name, _, short_help = COMMANDS[cmd_name]
            if self._listing:  # `raiden --help`: the line, without importing the module
                return TyperCommand(cmd_name, help=short_help, short_help=short_help)
            for name, command in _load_module(module_name, cmd_name).items():
                command.short_help = COMMANDS.get(name, (None, None, command.short_help))[2]
                self.commands.setdefault(name, command)
        return self.commands.get(cmd_name)

    def format_help(self, ctx: Context, formatter: HelpFormatter) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False

    def invoke(self, ctx: Context) -> Any:
        from raiden_platform.cli.output import error_line

        try:
            return super().invoke(ctx)
        except RaidenError as exc:
            from raiden_platform.cli.state import CliState

            state = ctx.obj if isinstance(ctx.obj, CliState) else None
            if state is not None and state.debug:
                raise
            if isinstance(exc, Interrupted):
                error_line(str(exc))
                raise typer.Exit(INTERRUPTED_EXIT) from None
            if isinstance(exc, UserError):
                error_line(str(exc))
                raise typer.Exit(USER_ERROR_EXIT) from None
            error_line(f"{exc} (rerun with --debug for details)")
            raise typer.Exit(FAILURE_EXIT) from None
        except KeyboardInterrupt:
            error_line("interrupted by Ctrl-C")
            raise typer.Exit(INTERRUPTED_EXIT) from None

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             windows_expand_args: bool = True, **extra: Any) -> Any:  # fmt: skip
        try:
            result = super().main(args, prog_name, complete_var, standalone_mode=False,
                                  windows_expand_args=windows_expand_args, **extra)  # fmt: skip
        except ClickException as exc:
            from raiden_platform.cli.output import error_line

            error_line(one_line(exc))
            if not standalone_mode:
                raise
            sys.exit(exc.exit_code)
        except typer.Abort:  # "no" (or end of input) at a confirmation prompt
            from raiden_platform.cli.output import error_line

            error_line("aborted: nothing was changed")
            if not standalone_mode:
                raise
            sys.exit(FAILURE_EXIT)
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else 0)


app = typer.Typer(
    cls=RaidenGroup,
    name="raiden",
    help="Record, convert, validate and upload robot demonstrations.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    # Plain help for the command list: Rich's help renderer (Markdown, syntax highlighting,
    # tracebacks) costs more than the rest of `raiden --help`. Commands keep Rich help.
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
    add_completion=False,
)


class _FirstRecordHandler(logging.Handler):
    """Makes the console's log handler (Rich's, on stderr) at the first record that reaches
    it: `raiden status` and `raiden label` log nothing, and need no Rich console."""

    _handler: logging.Handler | None = None

    def emit(self, record: logging.LogRecord) -> None:
        if self._handler is None:
            from raiden_platform.cli import output
            from raiden_platform.cli.log_handler import ConsoleLogHandler

            self._handler = ConsoleLogHandler(console=output.stderr, show_path=False,
                                              rich_tracebacks=False)  # fmt: skip
        self._handler.handle(record)


def _setup_logging(level: str) -> None:
    root = logging.getLogger("raiden_platform")
    root.handlers[:] = [_FirstRecordHandler()]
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
    """Record, convert, validate and upload robot demonstrations; every episode is tracked
    in SQL. Settings come from RAIDEN_* environment variables and an optional TOML file (see
    docs/settings.md)."""
    from raiden_platform.cli.state import CliState

    state = CliState(config_file=config, debug=debug)
    ctx.obj = state
    ctx.call_on_close(state.close)
    level = "DEBUG" if verbose else state.settings.log_level.upper()
    _setup_logging(level)


def main() -> None:
    app()
