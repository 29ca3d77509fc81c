"""What a newcomer runs in the first hour: `status` at any width, `show`, `discard`, episode
references, the task and teacher catalogue, and one-line usage errors."""

from __future__ import annotations

import json
import uuid

import pytest
from typer.testing import CliRunner

from raiden_platform.cli import output
from raiden_platform.cli.app import app
from raiden_platform.db import episodes, runs
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import EpisodeFile
from raiden_platform.db.states import FileKind, ProcessingState
from tests.fixtures.cli import one_line_error, run
from tests.fixtures.rows import add_episode, seed_catalog, validation_run

runner = CliRunner()
TRUNCATED = ("raw/pick_cube/0001/cameras/scene.db3: is 100000 bytes, the manifest says "
             "11571200: truncated or changed since recording")  # fmt: skip


@pytest.fixture
def seeded(db_url: str, monkeypatch: pytest.MonkeyPatch) -> list[uuid.UUID]:
    """Two episodes of a long-named task: one fine, one failed on a truncated file (with a
    validation run and a raw file)."""
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    engine = make_engine(db_url)
    task = "pick_cube_from_the_left_bin"
    with session_scope(make_session_factory(engine)) as session:
        seed_catalog(session, tasks=(task,), teachers=("Ada Lovelace",))
        kept = add_episode(session, 0, task=task, teacher="Ada Lovelace")
        failed = add_episode(session, 1, task=task, teacher="Ada Lovelace")
        session.add(EpisodeFile(episode_id=failed.id, kind=FileKind.RAW,
                                relative_path="cameras/scene.db3", bytes=11571200,
                                sha256="ab" * 32))  # fmt: skip
        run_id = runs.start_run(session, failed.id, runs.Stage.CONVERT, flow_run_id="f10w-1d",
                                converter_version="1.2")  # fmt: skip
        runs.finish_run(session, run_id, runs.RunOutcome.FAILED, error=TRUNCATED)
        check = runs.CheckRecord("robot_rate_hz", False, "error", 88.123456, 95.0, "too slow")
        validation_run(session, failed.id, check)
        episodes.set_processing_state(session, failed.id, ProcessingState.QUEUED)
        episodes.set_processing_state(session, failed.id, ProcessingState.FAILED, error=TRUNCATED)
        ids = [kept.id, failed.id]
    engine.dispose()
    return ids


@pytest.mark.parametrize("width", [80, 120])
def test_status_never_cuts_identity_columns(
    seeded: list[uuid.UUID], width: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(output.stdout, "width", width)
    text = run("status").stdout
    assert all(len(line) <= width for line in text.splitlines()), text
    for episode_id in seeded:
        assert str(episode_id)[:8] in text
    for cell in ("pick_cube_from_the_left_bin/0000", "pick_cube_from_the_left_bin/0001",
                 "success", "failed", "truncated"):  # fmt: skip
        assert cell in text, text
    assert "upload\ned" not in text and "uploaded" in text  # the legend wraps between words
    if width == 120:
        assert "Ada Lovelace" in text and "frames" in text


def test_show_prints_fields_files_checks_runs_and_locations(
    seeded: list[uuid.UUID], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(output.stdout, "width", 200)
    text = run("show", str(seeded[1])[:6]).stdout
    expected = ("processing_error", "truncated or changed since recording", "f10w-1d",
                "cameras/scene.db3", "11571200", "robot_rate_hz", "88.12", "raw/", "Locations",
                "Ada Lovelace", "converter_version", "attempt_count")  # fmt: skip
    for fragment in expected:
        assert fragment in text, fragment
    shown = json.loads(run("show", "pick_cube_from_the_left_bin/1", "--json").stdout)
    assert shown["fields"]["processing_state"] == "failed"
    assert shown["runs"][0]["flow_run_id"] == "f10w-1d"


def test_one_resolver_and_one_message_everywhere(seeded: list[uuid.UUID]) -> None:
    messages = {
        one_line_error(run(*command, "8"), "unknown episode '8'", "at least 4 hex digits").replace(
            "'8'", "X"
        )
        for command in (["show"], ["discard", "--yes"], ["view"])
    }
    messages.add(one_line_error(run("label", "8", "success")).replace("'8'", "X"))
    assert len(messages) == 1, messages
    prefix = str(seeded[0])[:4]
    assert "verdict success -> failure" in run("label", prefix, "failure").stdout


def test_discard_keeps_files_and_takes_the_episode_out(seeded: list[uuid.UUID]) -> None:
    one_line_error(run("discard", "pick_cube_from_the_left_bin/0"), "--yes")
    result = run("discard", "pick_cube_from_the_left_bin/0", "--yes")
    assert "recorded -> discarded; files kept" in result.stdout
    rows = json.loads(run("status", "--json", "--state", "discarded").stdout)["episodes"]
    assert [r["episode_id"] for r in rows] == [str(seeded[0])]
    assert "already discarded" in run("discard", str(seeded[0]), "--yes").stdout
    one_line_error(run("label", str(seeded[0]), "success"), "discarded")


def test_tasks_and_teachers_can_be_edited_renamed_and_removed(seeded: list[uuid.UUID]) -> None:
    one_line_error(run("task", "add", "ok_task", "-i", ""), "instruction")
    one_line_error(run("task", "add", "ok_task", "-i", "   "), "instruction")
    assert run("task", "add", "ok_task", "-i", "open it").exit_code == 0
    assert "'open it' -> 'open the drawer'" in run("task", "edit", "ok_task", "-i",
                                                   "open the drawer").stdout  # fmt: skip
    one_line_error(run("task", "edit", "ok_task", "-i", ""), "instruction")
    assert "renamed task 'ok_task' to 'open_drawer'" in run("task", "rename", "ok_task",
                                                            "open_drawer").stdout  # fmt: skip
    assert "removed task 'open_drawer'" in run("task", "remove", "open_drawer").stdout
    one_line_error(run("task", "remove", "pick_cube_from_the_left_bin"), "has 2 episodes")
    one_line_error(run("teacher", "rename", "Ada Lovelace", "Ada"), "has 2 episodes")
    assert run("teacher", "add", "Bob").exit_code == 0
    one_line_error(run("teacher", "rename", "Bob", "Ada Lovelace"), "already exists")
    assert "renamed teacher 'Bob' to 'Rob'" in run("teacher", "rename", "Bob", "Rob").stdout
    assert "removed teacher 'Rob'" in run("teacher", "remove", "Rob").stdout
    names = [t["name"] for t in json.loads(run("teacher", "list", "--json").stdout)]
    assert names == ["Ada Lovelace"]


def test_usage_errors_are_one_line(seeded: list[uuid.UUID]) -> None:
    line = one_line_error(runner.invoke(app, ["status", "--verdict", "maybe"]), "'maybe'",
                          "raiden status --help")  # fmt: skip
    assert "Value error" not in line and "╭" not in line
    one_line_error(runner.invoke(app, ["status", "-n", "0"]), "--limit")
    one_line_error(runner.invoke(app, ["status", "-n", "5", "--all"]), "not both")
    one_line_error(runner.invoke(app, ["task", "add", "x"]), "--instruction")
    one_line_error(runner.invoke(app, ["nosuch"]), "no such command 'nosuch'")
