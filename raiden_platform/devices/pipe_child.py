"""A device in a child process, driven by JSON messages over a pipe (no pickled data).

The camera process (`camera_process`) and the motor simulator (`sim/motor_process`) both run
this way, so that their SDK or simulation cannot take Python's GIL from the 100 Hz loops of
the process that drives them. The protocol is one request, one reply:

    request  {"command": NAME, "args": {...}}
    reply    {"ok": VALUE}  or  {"error": EXCEPTION_CLASS_NAME, "message": TEXT}

and the child's first message says whether it started (`{"ok": null}`, or an error). The
parent makes one call at a time (a lock: a helper thread and the main thread may both call),
and gives up on a child that did not answer in time: a late reply would otherwise be read as
the answer to the next request. A child that died is an error, never a hang.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import threading
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

from raiden_platform.errors import RaidenError

logger = logging.getLogger(__name__)

#: Makes the parent's error from a message (the device's name is added by it).
ErrorFactory = Callable[[str], RaidenError]
#: The child's handler: (command, args) -> a JSON-able value, or an exception to report.
Handler = Callable[[str, dict[str, Any]], Any]


# --- the child's side ------------------------------------------------------------------------


def _failure(exc: BaseException) -> bytes:
    return json.dumps({"error": type(exc).__name__, "message": str(exc)}).encode()


def report_started(conn: Connection, failure: BaseException | None = None) -> None:
    """The child's first message: started, or why not."""
    conn.send_bytes(b'{"ok": null}' if failure is None else _failure(failure))


def serve_requests(conn: Connection, handle: Handler, *, last: str) -> None:
    """Answer requests until the `last` command has been answered or the parent is gone. An
    exception from `handle` is reported to the parent, which raises it there."""
    while True:
        try:
            message = json.loads(conn.recv_bytes())
        except (EOFError, OSError):  # the parent went away
            return
        command = message["command"]
        try:
            reply = json.dumps({"ok": handle(command, message.get("args", {}))}).encode()
        except Exception as exc:
            reply = _failure(exc)
        try:
            conn.send_bytes(reply)
        except OSError:
            return
        if command == last:
            return


# --- the parent's side -----------------------------------------------------------------------


class PipeChild:
    """The parent's end: starts the child, makes calls, stops it.

    `error` builds the exception raised for a failure (its message names the device);
    `known_errors` maps exception class names the child may report to classes raised as they
    are (e.g. DeviceNotFoundError, which the CLI reports as something to fix)."""

    def __init__(
        self,
        name: str,
        error: ErrorFactory,
        known_errors: Mapping[str, Callable[[str], Exception]] | None = None,
    ) -> None:
        self.name = name
        self._error = error
        self._known = dict(known_errors or {})
        self._lock = threading.Lock()
        self._conn: Connection | None = None
        self._process: BaseProcess | None = None

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    @property
    def running(self) -> bool:
        return self._conn is not None

    def start(self, target: Callable[..., None], *args: Any, timeout_s: float) -> None:
        """Spawn `target(conn, *args)` (fork would copy the parent's threads' locks) and wait
        for its first message. On any failure nothing is left running."""
        context = mp.get_context("spawn")
        parent, child = context.Pipe()
        process = context.Process(target=target, args=(child, *args), name=self.name,
                                  daemon=True)  # fmt: skip
        try:
            process.start()
        except BaseException:
            parent.close()
            child.close()
            raise
        self._process = process  # only a started process: stop() joins it
        child.close()
        self._conn = parent
        try:
            if not parent.poll(timeout_s):
                raise self._error(f"its process did not start within {timeout_s:.0f} s")
            try:
                ready = json.loads(parent.recv_bytes())
            except (EOFError, OSError):
                process.join(1)
                raise self._error(
                    f"its process died while starting (exit code {process.exitcode})"
                ) from None
            self._raise_for(ready)
        except BaseException:
            self._abandon()
            raise

    def call(self, command: str, timeout_s: float, **args: Any) -> Any:
        """Send one request and return the child's answer (or raise what it reported)."""
        with self._lock:
            conn = self._conn
            if conn is None:
                raise self._error("its process is not running")
            try:
                conn.send_bytes(json.dumps({"command": command, "args": args}).encode())
                if not conn.poll(timeout_s):
                    self._abandon()  # a late reply would answer the next request
                    raise self._error(f"no answer to {command} in {timeout_s:g} s")
                reply = json.loads(conn.recv_bytes())
            except (EOFError, OSError) as exc:
                self._abandon()
                raise self._error(f"its process died ({exc or type(exc).__name__})") from exc
        self._raise_for(reply)
        return reply["ok"]

    def stop(self, command: str, timeout_s: float, join_s: float = 5.0) -> None:
        """Ask the child to finish with `command` (its last), then make sure it is gone."""
        if self._conn is not None:
            try:
                self.call(command, timeout_s)
            except RaidenError as exc:
                logger.warning("%s", exc)
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
        process, self._process = self._process, None
        if process is not None:
            process.join(join_s)
            if process.is_alive():
                process.kill()
                process.join()

    def _raise_for(self, reply: dict[str, Any]) -> None:
        if "error" not in reply:
            return
        known = self._known.get(reply["error"])
        if known is not None:
            raise known(reply["message"])
        raise self._error(reply["message"])

    def _abandon(self) -> None:
        """Close the pipe and kill the child (it stays to be joined by stop())."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._process is not None and self._process.is_alive():
            self._process.kill()
