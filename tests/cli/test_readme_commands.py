"""The README's command table matches the CLI: every command it names exists, every option
it shows is that command's, and the import's options are all listed."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import typer.main

from raiden_platform.cli.app import app

README = Path(__file__).resolve().parents[2] / "README.md"
OPTION = re.compile(r"(?<![\w-])(--?[A-Za-z][\w-]*)")


def _table_commands() -> list[str]:
    """Each `raiden ...` of the command table's first column (`\\|` is an escaped bar)."""
    commands = []
    for line in README.read_text().splitlines():
        if line.startswith("| `raiden "):
            first = re.split(r"(?<!\\)\|", line)[1]
            commands += re.findall(r"`(raiden [^`]+)`", first)
    return commands


def _resolve(text: str) -> Any:
    """The (sub)command the words name. Typer vendors its own click: duck-typed."""
    command: Any = typer.main.get_command(app)
    for word in text.split()[1:]:
        if word not in getattr(command, "commands", {}):
            break
        command = command.commands[word]
    return command


def _options(command: Any) -> set[str]:
    return {o for p in command.params for o in (*p.opts, *p.secondary_opts) if o.startswith("-")}


COMMANDS = _table_commands()


def test_the_table_lists_commands() -> None:
    assert len(COMMANDS) >= 20


@pytest.mark.parametrize("text", COMMANDS)
def test_every_option_the_table_shows_exists(text: str) -> None:
    command = _resolve(text)
    assert command.name != "raiden", f"{text!r} names no command"
    shown = set(OPTION.findall(text.replace("\\|", " ")))
    assert shown <= _options(command), (text, sorted(shown - _options(command)))


def test_the_import_row_lists_every_option_of_the_import() -> None:
    (row,) = [t for t in COMMANDS if t.startswith("raiden register --import")]
    assert OPTION.findall(row) == ["--import", "--upstream-db", "--reference-camera", "--teacher"]
    assert set(OPTION.findall(row)) == _options(_resolve(row)) - {"--help"}
