"""A finished Prefect state's result, read synchronously wherever it is read.

Prefect's `State.result()` chooses between sync and async by the current run context: a run
context left over in the thread, or a running event loop, makes it return a coroutine that no
caller here awaits (its result lost, and "coroutine State.aresult was never awaited" at
garbage collection). Every caller in this project is synchronous, so every one reads through
`state_result`.
"""

from __future__ import annotations

from typing import Any

from prefect.client.schemas.objects import State


def state_result(state: State[Any], *, raise_on_failure: bool = True) -> Any:
    """The state's result (raising its exception when it failed, unless told not to)."""
    return state.result(raise_on_failure=raise_on_failure, _sync=True)  # type: ignore[call-overload]
