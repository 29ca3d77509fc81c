"""`raiden convert` on simulated episodes: outputs, checks, a bad episode among good ones."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fixtures.cli import run
from tests.fixtures.episodes import RecordedEpisodes, record_episodes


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
    result = run("convert", "--all")
    assert result.exit_code == 1, result.output
    assert "left_wrist.db3: missing" in result.stdout
    assert "2 of 3 episodes converted and valid" in result.stdout
    assert "17/17 passed" in result.stdout
    processed = data / "processed" / "pick_cube"
    assert sorted(p.name for p in processed.iterdir()) == [raws[0].name, raws[2].name]
    again = run("convert", "pick_cube/0", str(raws[2]))
    assert again.exit_code == 0, again.output
    assert again.stdout.count("up to date") == 3  # each row, and the sum
    assert "2 of 2 episodes valid (0 converted, 2 already up to date)" in again.stdout
    assert "converted and valid" not in again.stdout
    # The id `raiden status` shows first names the episode here too (no database needed).
    prefix = json.loads((raws[0] / "metadata.json").read_text())["episode_id"][:8]
    by_id = run("convert", prefix)
    assert by_id.exit_code == 0 and "up to date" in by_id.stdout, by_id.output


def test_convert_needs_exactly_one_selection(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(tmp_path))
    result = run("convert")
    assert result.exit_code == 2 and "exactly one" in result.stderr
    result = run("convert", "--task", "pick_cube")
    assert result.exit_code == 2 and "no committed raw episodes" in result.stderr
    result = run("convert", "pick_cube/7")
    assert result.exit_code == 2 and "unknown episode 'pick_cube/7'" in result.stderr
    result = run("convert", "8")
    assert result.exit_code == 2 and "at least 4 hex digits" in result.stderr


def test_measured_values_are_shown_as_people_read_them() -> None:
    from raiden_platform.cli.convert_command import number

    assert number(0.6968213200000014) == "0.6968"
    assert number(50.0) == "50" and number(123456.78) == "123457"
    assert number(3) == 3 and number(None) is None
