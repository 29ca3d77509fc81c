"""Console log lines never break a URL mid-word."""

from __future__ import annotations

import io
import logging

import pytest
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


def test_the_cli_makes_its_console_handler_at_the_first_record(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`raiden` installs a handler that makes Rich's at the first record (status and label
    log nothing); a record then prints as ConsoleLogHandler prints it, on stderr."""
    from raiden_platform.cli import app as app_module

    app_module._setup_logging("INFO")
    handler = logging.getLogger("raiden_platform").handlers[0]
    assert handler._handler is None  # type: ignore[attr-defined]
    logging.getLogger("raiden_platform.tests").info("a short message")
    assert isinstance(handler._handler, ConsoleLogHandler)  # type: ignore[attr-defined]
    assert "INFO     a short message" in capsys.readouterr().err
