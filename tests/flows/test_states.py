"""A finished state's result is read synchronously even where Prefect would hand back a
coroutine (a running event loop in the thread, or a run context left over)."""

from __future__ import annotations

import asyncio
import inspect
from concurrent.futures import ThreadPoolExecutor

import pytest
from prefect.states import Completed, Failed

from flows.states import state_result


def test_the_result_is_a_value_inside_a_running_event_loop() -> None:
    async def read() -> tuple[object, object]:
        plain = Completed(data={"outcome": "uploaded"}).result()  # what Prefect does here
        if inspect.iscoroutine(plain):
            plain.close()  # never awaited: close it so it does not warn at collection
        return plain, state_result(Completed(data={"outcome": "uploaded"}))

    # A thread of its own: the test's thread may already count as inside a loop (the very
    # condition this guards against, left by an earlier test of the same worker).
    with ThreadPoolExecutor(max_workers=1) as pool:
        plain, ours = pool.submit(asyncio.run, read()).result()
    assert inspect.iscoroutine(plain)  # the trap: without _sync the caller gets a coroutine
    assert ours == {"outcome": "uploaded"}


def test_a_failed_state_raises_or_returns_its_exception() -> None:
    failed = Failed(data=ValueError("bad episode"))
    with pytest.raises(ValueError, match="bad episode"):
        state_result(failed)
    assert isinstance(state_result(failed, raise_on_failure=False), ValueError)
