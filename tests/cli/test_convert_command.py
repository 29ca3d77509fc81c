"""`raiden convert` on simulated episodes: outputs, checks, a bad episode among good ones."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from tests.fixtures.episodes import RecordedEpisodes, record_episodes

runner = CliRunner()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    return record_episodes(tmp_path_factory.mktemp("cli-convert"), episodes=3, duration_s=1.5)


def test_convert_all_reports_checks_and_goes_on_past_a_bad_episode(
    recorded: RecordedEpisodes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "data"
    raws = recorded.copy_to(data)
    (raws[1] / "cameras" / "left_wrist.db3").unlink()
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(data))
    result = runner.invoke(app, ["convert", "--all"], catch_exceptions=False)
    assert result.exit_code == 1, result.output
    assert "left_wrist.db3: missing" in result.stdout
    assert "2 of 3 episodes converted and valid" in result.stdout
    assert "17/17 passed" in result.stdout
    processed = data / "processed" / "pick_cube"
    assert sorted(p.name for p in processed.iterdir()) == [raws[0].name, raws[2].name]
    again = runner.invoke(app, ["convert", "pick_cube/0", str(raws[2])], catch_exceptions=False)
    assert again.exit_code == 0, again.output
    assert again.stdout.count("up to date") == 2


def test_convert_needs_exactly_one_selection(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(tmp_path))
    result = runner.invoke(app, ["convert"], catch_exceptions=False)
    assert result.exit_code == 2 and "exactly one" in result.stderr
    result = runner.invoke(app, ["convert", "--task", "pick_cube"], catch_exceptions=False)
    assert result.exit_code == 2 and "no committed raw episodes" in result.stderr
    result = runner.invoke(app, ["convert", "pick_cube/7"], catch_exceptions=False)
    assert result.exit_code == 2 and "no raw episode 'pick_cube/7'" in result.stderr
