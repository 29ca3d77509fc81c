"""`raiden demo` ends with a query by hand on the database it used, not a fixed data/raiden.db."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.engine import make_url

from raiden_platform.cli.demo_command import query_hint


def test_the_hint_names_the_sqlite_file_in_use(tmp_path: Path) -> None:
    database = tmp_path / "lab data" / "raiden.db"
    hint = query_hint(make_url(f"sqlite:///{database}"))
    assert hint == f"sqlite3 '{database}' \"select * from episode_status\""


def test_the_hint_on_postgresql_is_psql_without_the_password() -> None:
    hint = query_hint(make_url("postgresql+psycopg://raiden:secretpw@dbhost:5433/raiden"))
    assert hint == 'psql postgresql://raiden@dbhost:5433/raiden -c "select * from episode_status"'
    assert "secretpw" not in hint
