"""The JSON-over-pipe child of `camera_process` and `sim/motor_process`: one call at a time
from several threads, a child that does not answer in time is given up (its late reply can
never answer the next request), a child that died or failed to start is an error."""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection
from typing import Any

import pytest

from raiden_platform.devices.pipe_child import PipeChild, report_started, serve_requests
from raiden_platform.errors import DeviceError, DeviceNotFoundError


def _serve(conn: Connection, fail_start: bool) -> None:
    if fail_start:
        report_started(conn, DeviceNotFoundError("no camera with serial 42"))
        return

    def handle(command: str, args: dict[str, Any]) -> Any:
        if command == "echo":
            time.sleep(args.get("delay_s", 0.0))
            return args["value"]
        if command == "exit":
            os._exit(3)
        if command == "stop":
            return None
        raise ValueError(f"unknown command {command!r}")

    report_started(conn)
    serve_requests(conn, handle, last="stop")


def _child() -> PipeChild:
    return PipeChild("test-child", lambda message: DeviceError(f"test child: {message}"),
                     {"DeviceNotFoundError": DeviceNotFoundError})  # fmt: skip


def test_calls_from_several_threads_each_get_their_own_answer() -> None:
    child = _child()
    child.start(_serve, False, timeout_s=30)
    try:
        with ThreadPoolExecutor(4) as pool:
            answers = list(pool.map(lambda n: child.call("echo", 10, value=n, delay_s=0.01),
                                    range(40)))  # fmt: skip
        assert answers == list(range(40))
        with pytest.raises(DeviceError, match="unknown command 'nope'"):
            child.call("nope", 10)
        assert child.call("echo", 10, value="still answering") == "still answering"
    finally:
        child.stop("stop", 10)
    assert child.pid is None


def test_a_call_that_times_out_gives_up_on_the_child() -> None:
    child = _child()
    child.start(_serve, False, timeout_s=30)
    pid = child.pid
    assert pid is not None
    try:
        with pytest.raises(DeviceError, match=r"no answer to echo in 0\.2 s"):
            child.call("echo", 0.2, value="late", delay_s=2.0)
        assert not child.running
        # Never the late "late": the child is gone, and says so.
        with pytest.raises(DeviceError, match="not running"):
            child.call("echo", 10, value="next")
    finally:
        child.stop("stop", 10)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_child_that_dies_is_an_error_not_a_hang() -> None:
    child = _child()
    child.start(_serve, False, timeout_s=30)
    began = time.monotonic()
    try:
        with pytest.raises(DeviceError, match="its process died"):
            child.call("exit", 30)
    finally:
        child.stop("stop", 10)
    assert time.monotonic() - began < 10


def test_a_child_that_cannot_start_raises_its_error_here() -> None:
    child = _child()
    with pytest.raises(DeviceNotFoundError, match="serial 42"):
        child.start(_serve, True, timeout_s=30)
    assert not child.running
    began = time.monotonic()
    child.stop("stop", 10)  # nothing left to stop: no error, no wait
    assert time.monotonic() - began < 1 and child.pid is None
