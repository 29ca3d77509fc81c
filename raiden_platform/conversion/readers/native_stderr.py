"""librealsense's ROS bag code prints its complaints about a damaged file straight to the
process's stderr (console_bridge: `Error:   <what>` then `at line N in <source file>`), past
Python's logging. A refused episode must be one line, so while a RealSense recording is read
the process's fd 2 goes through a pipe: those messages become DEBUG log records, every other
byte is passed on to the real stderr unchanged.

Process-wide and reference-counted: the first reader to enter installs the pipe, the last to
leave restores fd 2 (and waits until everything written meanwhile is passed on).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import threading
from collections.abc import Iterator
from contextlib import contextmanager

logger = logging.getLogger(__name__)

#: console_bridge's message heads (the level is padded to a fixed width).
_HEAD = re.compile(rb"^(Error|Warning|Info|Debug):\s{1,8}\S")
_WHERE = re.compile(rb"^\s+at line \d+ in \S+")

_lock = threading.Lock()
_users = 0
_saved_fd: int | None = None
_thread: threading.Thread | None = None


def _write(out_fd: int, data: bytes) -> None:
    with contextlib.suppress(OSError):  # stderr itself is gone: nothing to tell anyone
        os.write(out_fd, data)


def _forward(read_fd: int, out_fd: int) -> None:
    """Pass lines on, except console_bridge messages (a head line and its `at line` line).
    Owns both descriptors: a child process that inherited the pipe can keep it open after
    the last reader left, and this thread then drains it on its own."""
    try:
        _copy(read_fd, out_fd)
    finally:
        os.close(out_fd)


def _copy(read_fd: int, out_fd: int) -> None:
    pending = b""
    held: bytes | None = None  # a head line, kept until the next line shows what it is
    with os.fdopen(read_fd, "rb", buffering=0) as pipe:
        while chunk := pipe.read(65536):
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for line in lines:
                if held is not None:
                    if _WHERE.match(line):
                        logger.debug("librealsense: %s %s", held.decode(errors="replace"),
                                     line.strip().decode(errors="replace"))  # fmt: skip
                        held = None
                        continue
                    _write(out_fd, held + b"\n")
                    held = None
                if _HEAD.match(line):
                    held = line
                else:
                    _write(out_fd, line + b"\n")
    for rest in (held, pending):
        if rest:
            _write(out_fd, rest + (b"\n" if rest is held else b""))


@contextmanager
def quiet_native_stderr() -> Iterator[None]:
    global _users, _saved_fd, _thread
    with _lock:
        if _users == 0:
            read_fd, write_fd = os.pipe()
            _saved_fd = os.dup(2)
            os.dup2(write_fd, 2)
            os.close(write_fd)
            _thread = threading.Thread(target=_forward, args=(read_fd, os.dup(_saved_fd)),
                                       name="native-stderr", daemon=True)  # fmt: skip
            _thread.start()
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0 and _saved_fd is not None and _thread is not None:
                os.dup2(_saved_fd, 2)  # closes the pipe's last write end: the thread drains
                _thread.join(timeout=1)  # longer only if a child still holds the pipe
                os.close(_saved_fd)
                _saved_fd, _thread = None, None
