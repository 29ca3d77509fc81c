"""`raiden db`: the forms the README and the command's help show work as written."""

from __future__ import annotations

import pytest

from raiden_platform.db import migrate
from tests.fixtures.cli import run


@pytest.fixture
def cli_db(db_url: str, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    return db_url


def test_downgrade_minus_one_with_yes_as_documented(cli_db: str) -> None:
    head = migrate.head_revision()
    result = run("db", "downgrade", "-1", "--yes")
    assert result.exit_code == 0, result.output
    assert f"downgraded: {head} -> " in result.stdout
    assert f"-> {head}" not in result.stdout
    assert run("db", "upgrade").exit_code == 0
    again = run("db", "downgrade", "--yes", "-1")  # the other order works too
    assert again.exit_code == 0, again.output
    assert f"downgraded: {head} -> " in again.stdout


def test_downgrade_rejects_an_unknown_option(cli_db: str) -> None:
    result = run("db", "downgrade", "-1", "--yse")
    assert result.exit_code == 2
    assert "--yse" in result.output
