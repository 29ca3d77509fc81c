"""The recording edges of the first hour: prompts that ask again, Ctrl-C that says what was
kept (exit 130), the summary telling the truth about the database, `register` naming every
unknown name at once, and upstream imports whose task/index is taken."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli import record_commands
from raiden_platform.cli.app import app
from raiden_platform.db.engine import make_engine, make_session_factory
from tests.cli.test_record import _interactive_record, _prepare, _small_rig
from tests.fixtures.episodes import RecordedEpisodes
from tests.fixtures.processing_episodes import register_copies
from tests.fixtures.upstream import make_upstream_episode

runner = CliRunner()


def _scripted(monkeypatch: pytest.MonkeyPatch, answers: list[str]) -> list[str]:
    """Answer the record prompts from `answers`; returns what was printed."""
    printed: list[str] = []
    monkeypatch.setattr(record_commands, "_is_terminal", lambda: True)
    monkeypatch.setattr(record_commands, "_ask", lambda prompt: answers.pop(0))
    monkeypatch.setattr(record_commands, "info", printed.append)
    return printed


def _upgraded_data_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh data directory under `tmp_path`, its default SQLite database upgraded."""
    data = tmp_path / "data"
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(data))
    assert runner.invoke(app, ["db", "upgrade"]).exit_code == 0
    return data


def test_a_task_typo_is_asked_again_with_the_closest_name(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _prepare()
    cli = runner.invoke(app, ["status"])  # a state to build sessions from
    assert cli.exit_code == 0
    from raiden_platform.cli.state import CliState

    sessions = CliState().sessions()
    printed = _scripted(monkeypatch, ["pick_cub", "pick_cube", "1"])
    assert record_commands._resolve_task_teacher(sessions, None, None) == (
        "pick_cube", "pick it", "ada")  # fmt: skip
    assert any("no task 'pick_cub': did you mean pick_cube?" in line for line in printed)
    # + new asks the name and the instruction once, without asking to confirm it.
    printed = _scripted(monkeypatch, ["+ new", "open_drawer", "", "open the drawer", "ada"])
    assert record_commands._resolve_task_teacher(sessions, None, None) == (
        "open_drawer", "open the drawer", "ada")  # fmt: skip
    assert "added task 'open_drawer'" in printed


@pytest.mark.slow
def test_ctrl_c_while_recording_exits_130_and_says_what_was_kept(tmp_path: Path) -> None:
    _prepare()
    with _interactive_record(_small_rig(tmp_path), exit_status=130) as terminal:
        terminal.expect("ready: start an episode")
        terminal.send(b"\n")
        terminal.expect("recording: stop")
        terminal.send(b"\n")
        terminal.expect("verdict:")
        terminal.send(b"s")
        terminal.expect("ready: start an episode")
        terminal.send(b"\n")
        terminal.expect("recording: stop")
        os.kill(terminal.pid, signal.SIGINT)  # what Ctrl-C sends (the pty is no controlling tty)
        terminal.expect("pick_cube/0001")
        terminal.expect("interrupted by Ctrl-C while recording: pick_cube/0001 kept as "
                        "incomplete in")  # fmt: skip
        terminal.expect("1 episode saved (pick_cube/0000)")
    status = json.loads(runner.invoke(app, ["status", "--json"]).stdout)
    assert [e["recording_state"] for e in status["episodes"]] == ["incomplete", "recorded"]


@pytest.mark.slow
def test_ctrl_c_at_the_ready_prompt_says_nothing_was_recorded(tmp_path: Path) -> None:
    _prepare()
    with _interactive_record(_small_rig(tmp_path), exit_status=130) as terminal:
        terminal.expect("ready: start an episode")
        os.kill(terminal.pid, signal.SIGINT)
        terminal.expect("interrupted by Ctrl-C at the ready prompt: nothing was recorded")


def test_register_names_every_unknown_name_at_once(
    fixture_episodes: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Episodes saved while the database was away, whose task and teacher it never knew."""
    data = _upgraded_data_dir(tmp_path, monkeypatch)
    fixture_episodes.copy_to(data)
    result = runner.invoke(app, ["register"])
    assert result.exit_code == 2, result.output
    line = result.stderr.strip()
    assert "\n" not in line and "3 of 3 episodes not registered" in line
    assert "task 'pick_cube'" in line and "teacher 'ada'" in line
    for args in (["task", "add", "pick_cube", "-i", "pick"], ["teacher", "add", "ada"]):
        assert runner.invoke(app, args).exit_code == 0
    again = runner.invoke(app, ["register"])
    assert again.exit_code == 0 and again.stdout.count("registered raw/pick_cube/") == 3


def test_an_import_whose_index_is_taken_is_one_line_and_can_go_under_another_task(
    fixture_episodes: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = _upgraded_data_dir(tmp_path, monkeypatch)
    engine = make_engine(f"sqlite:///{data / 'raiden.db'}")
    register_copies(fixture_episodes, data, make_session_factory(engine))
    engine.dispose()
    up = tmp_path / "up"
    make_upstream_episode(fixture_episodes.raw_dirs[0], up, "pick_cube", 0)
    result = runner.invoke(app, ["register", "--import", str(up)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    line = result.stderr.strip()
    assert "\n" not in line and "pick_cube/0000 is already taken" in line
    assert "--as-task NAME" in line and "nothing of them was registered" in line
    before = json.loads(runner.invoke(app, ["status", "--json"]).stdout)["total"]
    assert before == 3
    renamed = runner.invoke(app, ["register", "--import", str(up), "--as-task", "pick_cube_up"])
    assert renamed.exit_code == 0, renamed.output
    status = json.loads(runner.invoke(app, ["status", "--json", "--task", "pick_cube_up"]).stdout)
    assert [(e["task"], e["episode_index"]) for e in status["episodes"]] == [("pick_cube_up", 0)]


def test_an_empty_import_adds_no_teacher(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _upgraded_data_dir(tmp_path, monkeypatch)
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["register", "--import", str(tmp_path / "empty")])
    assert result.exit_code == 0 and "no upstream episodes" in result.stdout
    assert json.loads(runner.invoke(app, ["teacher", "list", "--json"]).stdout) == []
