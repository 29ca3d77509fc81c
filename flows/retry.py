"""Which failures are worth a retry, and the task options that retry them with backoff.

Transient: the database unreachable or locked, the object store unreachable or refusing a
request. Never retried: bad input (EpisodeDataError), a lost claim (ConcurrentUpdateError), a
checksum that does not match a local file (it would not match the next time either), bugs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from prefect.client.schemas.objects import State, TaskRun
from prefect.tasks import Task, exponential_backoff
from sqlalchemy.exc import DBAPIError, DisconnectionError, OperationalError

from flows.states import state_result
from raiden_platform.errors import (
    ChecksumMismatchError,
    DatabaseUnavailableError,
    RawEpisodeUnavailableError,
    StorageError,
)

JITTER = 0.2  # each delay varies by up to +-20 %, so workers that failed together spread out


def is_transient_db_error(exc: BaseException) -> bool:
    if isinstance(exc, DatabaseUnavailableError | DisconnectionError | OperationalError):
        return True
    return isinstance(exc, DBAPIError) and exc.connection_invalidated


def is_transient_storage_error(exc: BaseException) -> bool:
    if isinstance(exc, RawEpisodeUnavailableError):
        return False  # not uploaded yet: a later sweep tries again, without holding a slot
    if isinstance(exc, ChecksumMismatchError):
        return exc.found_in != "local file"  # damaged on the way: sending again can fix it
    return isinstance(exc, StorageError)


def _exception(state: State[Any]) -> BaseException | None:
    try:
        state_result(state)
    except BaseException as exc:
        return exc
    return None


def retry_on_db_error(task: Task[Any, Any], task_run: TaskRun, state: State[Any]) -> bool:
    exc = _exception(state)
    return exc is not None and is_transient_db_error(exc)


def retry_on_storage_error(task: Task[Any, Any], task_run: TaskRun, state: State[Any]) -> bool:
    exc = _exception(state)
    return exc is not None and (is_transient_storage_error(exc) or is_transient_db_error(exc))


RetryCondition = Callable[[Task[Any, Any], TaskRun, State[Any]], bool]


def backoff(retries: int, first_delay_s: float) -> list[float]:
    """first, 2x, 4x, ... (Prefect's exponential_backoff), one delay per retry."""
    return exponential_backoff(first_delay_s)(retries) if retries else []


def _options(retries: int, first_delay_s: float, condition: RetryCondition) -> dict[str, Any]:
    return {
        "retries": retries,
        "retry_delay_seconds": backoff(retries, first_delay_s),
        "retry_jitter_factor": JITTER,
        "retry_condition_fn": condition,
    }


def db_retry_options(retries: int, first_delay_s: float) -> dict[str, Any]:
    """`with_options` arguments for a database step."""
    return _options(retries, first_delay_s, retry_on_db_error)


def upload_retry_options(retries: int, first_delay_s: float) -> dict[str, Any]:
    """`with_options` arguments for the upload (a store error, or the DB while recording)."""
    return _options(retries, first_delay_s, retry_on_storage_error)
