from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlalchemy import func, select
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from raiden_platform.db import migrate
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import Task
from raiden_platform.errors import UserError
from tests.fixtures.cli import one_line_error, run
from tests.fixtures.rows import add_episode, seed_catalog

runner = CliRunner()


@pytest.fixture
def cli_db(db_url: str, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    return db_url


def _task_count(url: str) -> int:
    engine = make_engine(url)
    try:
        with session_scope(make_session_factory(engine)) as session:
            return int(session.scalar(select(func.count()).select_from(Task)) or 0)
    finally:
        engine.dispose()


def test_new_user_walkthrough_on_the_default_sqlite() -> None:
    database = Path.cwd() / "data" / "raiden.db"
    one_line_error(run("status"), "raiden db upgrade")
    assert not database.exists(), "a failed status must not create an empty database"

    head = migrate.head_revision()  # every engineer's branch adds revisions
    assert f"upgraded: empty -> {head}" in run("db", "upgrade").stdout
    assert database.exists()
    assert f"already at {head}" in run("db", "upgrade").stdout
    assert "up to date" in run("db", "current").stdout

    assert run("task", "add", "pick_cube", "--instruction", "pick up the cube").exit_code == 0
    assert run("teacher", "add", "Ada Lovelace").exit_code == 0
    assert "pick up the cube" in run("task", "list").stdout
    teachers = json.loads(run("teacher", "list", "--json").stdout)
    assert [t["name"] for t in teachers] == ["Ada Lovelace"]

    result = run("status")
    assert result.exit_code == 0 and "no episodes recorded yet" in result.stdout
    payload = json.loads(run("status", "--json").stdout)
    assert payload["total"] == 0 and payload["tasks"][0]["task"] == "pick_cube"


def test_status_and_label(cli_db: str) -> None:
    engine = make_engine(cli_db)
    with session_scope(make_session_factory(engine)) as session:
        seed_catalog(session)
        episode_ids = [add_episode(session, i).id for i in range(3)]
    engine.dispose()

    table = run("status").stdout
    assert "pick_cube/0002" in table and "newest 3 of 3" in table
    rows = json.loads(run("status", "--json", "--limit", "2").stdout)["episodes"]
    assert [r["episode_index"] for r in rows] == [2, 1]

    assert "success -> failure" in run("label", "pick_cube/1", "failure").stdout
    assert "failure -> pending" in run("label", str(episode_ids[1])[:8], "pending").stdout
    failures = json.loads(run("status", "--json", "--verdict", "pending").stdout)
    assert [r["episode_id"] for r in failures["episodes"]] == [str(episode_ids[1])]
    assert json.loads(run("status", "--json", "--state", "none").stdout)["total"] == 3
    assert json.loads(run("status", "--json", "--state", "uploaded").stdout)["total"] == 0


def test_user_errors_are_one_line_and_change_nothing(cli_db: str) -> None:
    assert run("task", "add", "pick_cube", "-i", "first").exit_code == 0
    before = _task_count(cli_db)
    one_line_error(run("task", "add", "pick_cube", "-i", "again"), "already exists")
    one_line_error(run("task", "add", "bad name", "-i", "x"), "invalid task name")
    assert _task_count(cli_db) == before
    one_line_error(run("status", "--task", "nope"), "unknown task 'nope'")
    one_line_error(run("status", "--state", "done"), "unknown state 'done'")
    one_line_error(run("label", "pick_cube/7", "success"), "unknown episode")
    one_line_error(run("label", "deadbeef", "success"), "unknown episode")


def test_usage_errors_exit_non_zero(cli_db: str) -> None:
    result = runner.invoke(app, ["label", "pick_cube/1", "great"])
    assert result.exit_code == 2 and "great" in result.output


def test_unreachable_database_names_host_not_password(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(
        "RAIDEN_DATABASE_URL", "postgresql+psycopg://raiden:hunter2@127.0.0.1:1/raiden"
    )
    result = run("status")
    one_line_error(result, "127.0.0.1:1", "raiden:***@")
    assert "hunter2" not in result.output


@pytest.mark.parametrize(
    "backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]
)
def test_database_without_schema_says_upgrade(
    empty_db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", empty_db_url)
    if empty_db_url.startswith("sqlite"):
        make_engine(empty_db_url).dispose()
        Path(empty_db_url.removeprefix("sqlite:///")).touch()
    one_line_error(run("task", "list"), "no schema yet", "raiden db upgrade")
    assert "no schema" in run("db", "current").stdout


def test_database_behind_the_code_says_upgrade(
    cli_db: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(migrate, "head_revision", lambda: "0002")
    one_line_error(run("task", "list"), "behind 0002", "raiden db upgrade")


def test_unwritable_data_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(blocker / "data"))
    one_line_error(run("db", "upgrade"), str(blocker), "RAIDEN_DATA_DIR")


def test_bad_config_file(tmp_path: Path) -> None:
    config = tmp_path / "raiden.toml"
    config.write_text("colour = 'blue'\n")
    one_line_error(run("--config", str(config), "status"), "unknown setting 'colour'")


def test_downgrade_needs_confirmation(cli_db: str) -> None:
    one_line_error(run("db", "downgrade", "base"), "--yes")
    assert "up to date" in run("db", "current").stdout
    assert f"{migrate.head_revision()} -> empty" in run("db", "downgrade", "base", "--yes").stdout
    one_line_error(run("task", "list"), "raiden db upgrade")
    one_line_error(run("db", "downgrade", "nonsense", "--yes"), "nonsense")


def test_debug_shows_the_exception() -> None:
    result = runner.invoke(app, ["--debug", "status"])
    assert isinstance(result.exception, UserError)


def test_version_and_help() -> None:
    assert "raiden-platform" in run("--version").stdout
    help_text = run("--help").stdout
    for command in ("status", "label", "db", "task", "teacher", "demo"):
        assert command in help_text
