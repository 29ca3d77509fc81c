"""Console output: Rich tables on stdout, errors on stderr. Only the CLI prints.

The two Rich consoles, `stdout` and `stderr`, are made when first used (a module attribute
looked up by `__getattr__`): loading rich.console costs a third of what `raiden label`
spends beyond its libraries, and a line of plain text (`info`) does not need it."""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Collection, Iterable, Sequence
from datetime import datetime
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # loaded by the first console or table: `raiden label` needs neither
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    stdout: Console
    stderr: Console

# Piped output (`raiden status | less`) would default to 80 columns and crop the tables;
# 160 fits them. A terminal's own width, or $COLUMNS, wins.
PIPE_WIDTH = 160


def _terminal_size_known() -> bool:
    """Whether stdout is a terminal that reports its size (not a pipe, a file or a capture)."""
    try:
        os.get_terminal_size(sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):
        return False
    return True


def _stdout_console() -> Console:
    from rich.console import Console, ConsoleDimensions

    class _StdoutConsole(Console):
        """Stdout, its width decided at each print: the environment when it is made is only
        the first command's (a test's COLUMNS, say)."""

        def __init__(self) -> None:
            super().__init__(highlight=False, soft_wrap=True)
            self._width = None  # Console's own __init__ fixes $COLUMNS as it is now

        @property
        def size(self) -> ConsoleDimensions:
            size = super().size
            if self._width is None and not os.environ.get("COLUMNS") and not _terminal_size_known():
                return ConsoleDimensions(PIPE_WIDTH, size.height)
            return size

        @size.setter
        def size(self, new_size: tuple[int, int]) -> None:
            self._width, self._height = new_size

    return _StdoutConsole()


def _stderr_console() -> Console:
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


_CONSOLES = {"stdout": _stdout_console, "stderr": _stderr_console}


def _console(name: str) -> Console:
    console: Console | None = globals().get(name)
    if console is None:
        console = globals()[name] = _CONSOLES[name]()
    return console


def __getattr__(name: str) -> Any:
    """`stdout` and `stderr`, made at the first use and kept."""
    if name not in _CONSOLES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return _console(name)


def error_line(message: str) -> None:
    from rich.text import Text

    # Text, not markup: a message may contain brackets.
    _console("stderr").print(Text.assemble(("error:", "bold red"), " ", message))


#: What Rich would change in a line printed without markup: `:name:` may be an emoji code.
_EMOJI_CODE = re.compile(r":\S*?:")


def info(message: str) -> None:
    """One line as it is. A printable line without an emoji code is what Rich would print
    (no markup, highlighting or wrapping on this console), so it is written directly; any
    other goes through Rich, which replaces emoji codes and control characters."""
    if message.isprintable() and not _EMOJI_CODE.search(message):
        sys.stdout.write(message + "\n")
        sys.stdout.flush()
    else:
        _console("stdout").print(message, markup=False)


def print_json(data: Any) -> None:
    # Plain text, not Rich: scripts parse this.
    print(json.dumps(data, indent=2, sort_keys=False, default=str))


def when(value: datetime | None, *, seconds: bool = True) -> str:
    if value is None:
        return "-"
    return value.strftime("%Y-%m-%d %H:%M:%S" if seconds else "%Y-%m-%d %H:%M")


# Only free text may wrap; identifiers, states and numbers stay on one line (and skipping
# Rich's wrap step keeps the status tables cheap to render).
WRAPPING = frozenset({"instruction", "message", "error", "warnings", "reason"})


def literal(text: str, style: str = "") -> Text | str:
    """`text` as Rich would print it as markup, made without parsing it: Rich keeps a string
    without `[` or an emoji code as it is, and skipping its emoji table (what parsing would
    load) is a few milliseconds of `raiden status`. Other text stays a string, for Rich."""
    from rich.text import Text

    if "[" in text or _EMOJI_CODE.search(text):
        return text
    return Text(text, style=style)


def _cell(value: Any) -> str:
    return f" {'-' if value is None else value} "


def table(title: str | None, headers: Sequence[str], rows: Iterable[Sequence[Any]],
          wrap: Collection[str] = ()) -> Table:  # fmt: skip
    """A Rich table. Cells carry their own one-space padding. Without free-text columns (and
    `wrap`, more columns that may wrap in a narrow terminal), each column is one multi-line
    cell: it renders the same (rows have no rules between them and nothing wraps) at a tenth
    of Rich's per-cell cost, which keeps `raiden status` fast."""
    from rich.table import Table
    from rich.text import Text

    out = Table(title=None if title is None else literal(title, "table.title"),
                title_justify="left", header_style="bold", padding=0)  # fmt: skip
    wraps = [header in WRAPPING or header in wrap for header in headers]
    for header, wraps_here in zip(headers, wraps, strict=True):
        out.add_column(literal(f" {header} "), overflow="fold", no_wrap=not wraps_here)
    cells = [[_cell(value) for value in row] for row in rows]
    if any(wraps) or not cells:
        for row in cells:
            out.add_row(*(Text(cell) for cell in row))
    else:
        out.add_row(*(Text("\n".join(column)) for column in zip(*cells, strict=True)))
    return out
