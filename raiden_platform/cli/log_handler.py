"""The console's log lines: Rich's columns (time, level, message) for lines that fit; a line
that would not fit (a long URL, a path) is printed whole after its level, for the terminal to
wrap, so that no URL is broken mid-word into two lines that cannot be copied."""

from __future__ import annotations

import logging
from datetime import datetime
from typing import TYPE_CHECKING

from rich.logging import RichHandler
from rich.text import Text

if TYPE_CHECKING:
    from rich.console import ConsoleRenderable
    from rich.traceback import Traceback

#: What the time and level columns take before the message.
COLUMNS_BEFORE_MESSAGE = 30


class ConsoleLogHandler(RichHandler):
    def render(
        self,
        *,
        record: logging.LogRecord,
        traceback: Traceback | None,
        message_renderable: ConsoleRenderable,
    ) -> ConsoleRenderable:
        fits = (
            COLUMNS_BEFORE_MESSAGE
            + (message_renderable.cell_len if isinstance(message_renderable, Text) else 0)
            <= self.console.width
        )
        if fits or traceback is not None or not isinstance(message_renderable, Text):
            return super().render(
                record=record, traceback=traceback, message_renderable=message_renderable
            )
        when = datetime.fromtimestamp(record.created).strftime("[%x %X]")
        level = (f"{record.levelname:<8}", f"logging.level.{record.levelname.lower()}")
        return Text.assemble((when, "log.time"), " ", level, " ", message_renderable)
