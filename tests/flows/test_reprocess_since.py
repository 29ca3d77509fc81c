"""`reprocess -p since=...`: a date or a time without a zone, as a person types it, is UTC."""

from __future__ import annotations

import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta, timezone

import pytest

from flows.states import state_result
from flows.sweep import as_utc, reprocess


@pytest.fixture
def new_york(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A local zone that is not UTC, so "naive means local" and "naive means UTC" differ."""
    monkeypatch.setenv("TZ", "America/New_York")
    time.tzset()
    yield
    monkeypatch.undo()
    time.tzset()


def test_a_naive_time_is_utc_whatever_the_local_zone(new_york: None) -> None:
    assert as_utc(datetime(2026, 12, 1)) == datetime(2026, 12, 1, tzinfo=UTC)
    assert as_utc(datetime(2026, 12, 1, 8, 30)) == datetime(2026, 12, 1, 8, 30, tzinfo=UTC)
    paris = timezone(timedelta(hours=1))
    assert as_utc(datetime(2026, 12, 1, 1, tzinfo=paris)) == datetime(2026, 12, 1, tzinfo=UTC)
    assert as_utc(None) is None


def test_reprocess_takes_a_date_as_the_parameters_of_a_deployment_run_give_it(
    sessions: object, db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The string `prefect deployment run ... -p since=2026-12-01` sends; nothing recorded
    # since a later date, so nothing is reprocessed (it failed on the naive datetime before).
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    state = reprocess(task="pick_cube", since="2099-01-01", return_state=True)  # type: ignore[arg-type]
    assert state.is_completed(), state.message
    # _sync: Prefect picks sync or async by the run context, which an earlier test in the
    # same worker may leave behind; a coroutine here would never be awaited.
    assert state_result(state) == {}
