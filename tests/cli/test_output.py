from __future__ import annotations

import io

import pytest
from rich.console import Console
from rich.table import Table
from rich.text import Text

from raiden_platform.cli import output
from raiden_platform.cli.output import table


def _render(renderable: Table) -> str:
    console = Console(file=io.StringIO(), width=120, color_system=None)
    console.print(renderable)
    return console.file.getvalue()  # type: ignore[attr-defined]


def test_fast_table_renders_like_one_cell_per_value() -> None:
    headers = ["episode", "task/index", "frames"]
    rows = [("3f2a9c1d", "pick_cube/0001", 900), ("77aa0b12", "stack/0012", None)]
    reference = Table(title="T", title_justify="left", header_style="bold", padding=0)
    for header in headers:
        reference.add_column(f" {header} ", no_wrap=True)
    for row in rows:
        reference.add_row(*(Text(f" {'-' if v is None else v} ") for v in row))
    assert _render(table("T", headers, rows)) == _render(reference)
    assert " - " in _render(table("T", headers, rows))


def test_free_text_columns_still_wrap() -> None:
    rendered = _render(table(None, ["name", "instruction"], [("t", "word " * 40)]))
    assert len(rendered.splitlines()) > 5


def test_empty_table_has_headers() -> None:
    assert "episode" in _render(table(None, ["episode"], []))


LINES = [
    "episode 3f2a9c1d-0000-4000-8000-000000000000 (pick_cube/0003): verdict pending -> success",
    "task added: pick_cube [bold]not markup[/bold] (Zoë, 東京)",
    "an emoji code :smile: and :not_an_emoji: and a:b:c",
    "a URL http://127.0.0.1:8765/episodes?x=1 and a time 08:45:12",
    "a tab\there, a CR\rthere, an escape \x1b[31m, a no-break\u00a0space",
    "two\nlines",
    "x" * 500,
    "",
]


@pytest.mark.parametrize("line", LINES)
def test_info_prints_a_line_as_rich_does(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Plain lines skip Rich (`raiden label` loads no console); what they print is Rich's."""
    reference = Console(file=io.StringIO(), highlight=False, soft_wrap=True, width=80)
    reference.print(line, markup=False)
    output.info(line)
    assert capsys.readouterr().out == reference.file.getvalue()  # type: ignore[attr-defined]
