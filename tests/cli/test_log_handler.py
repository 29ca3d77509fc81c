"""Console log lines never break a URL mid-word."""

from __future__ import annotations

import io
import logging

from rich.console import Console

from raiden_platform.cli.log_handler import ConsoleLogHandler

URL = "file:///data/object-store/raiden/sim/pick_cube/123e4567-e89b-12d3-a456-426614174000/raw"


def _logged(message: str) -> str:
    out = io.StringIO()
    logger = logging.getLogger("tests.log_handler")
    logger.handlers[:] = [ConsoleLogHandler(console=Console(file=out, width=80, soft_wrap=True),
                                            show_path=False)]  # fmt: skip
    logger.propagate = False
    logger.warning(message)
    return out.getvalue()


def test_a_long_url_stays_whole_on_one_line() -> None:
    text = _logged(f"uploaded pick_cube/0000 to {URL}")
    assert URL in text.splitlines()[0] and "WARNING" in text


def test_a_short_line_keeps_the_columns() -> None:
    text = _logged("a short message")
    assert len(text.splitlines()) == 1 and "WARNING  a short message" in text
