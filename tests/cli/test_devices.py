from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli import output
from raiden_platform.cli.app import app
from tests.fakes.input_device import FakeInputDevices
from tests.recording.kill_injection import small_rig_file

REPO = Path(__file__).resolve().parents[2]
runner = CliRunner()


def test_devices_on_the_simulated_rig() -> None:
    result = runner.invoke(app, ["devices", "--rig", str(REPO / "config/rig.sim.toml")])
    assert result.exit_code == 0, result.output
    assert result.stdout.count("motors answer") == 4
    assert "handle answers" in result.stdout
    assert "scene (reference clock)" in result.stdout and " NO " not in result.stdout
    assert result.stdout.count("its software device recorded") == 3  # each camera, for real
    assert "Foot pedal" in result.stdout and "no [pedal] table" in result.stdout


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    """Wide enough that a message with a temp path stays on one line, so it can be matched."""
    monkeypatch.setattr(output.stdout, "width", 400)


def _devices_with_pedal(tmp_path: Path, table: str) -> tuple[int, str]:
    rig = small_rig_file(tmp_path)
    rig.write_text(rig.read_text() + "\n" + table)
    result = runner.invoke(app, ["devices", "--rig", str(rig)])
    assert "Traceback" not in result.output
    pedal_table = result.stdout.split("Foot pedal", 1)[1]
    return result.exit_code, pedal_table


def test_a_pedal_that_is_there_is_listed_as_reachable(tmp_path: Path) -> None:
    pedal = FakeInputDevices(tmp_path / "input")
    try:
        code, listing = _devices_with_pedal(tmp_path, pedal.toml())
    finally:
        pedal.unplug()
    assert code == 0, listing
    assert "'FootSwitch'" in listing and "30/48/46" in listing and " yes " in listing
    assert f"{pedal.node} (PCsensor FootSwitch Keyboard) opens for reading" in listing


def test_an_absent_optional_pedal_is_listed_but_does_not_fail(tmp_path: Path) -> None:
    pedal = FakeInputDevices(tmp_path / "input")
    pedal.unplug()
    code, listing = _devices_with_pedal(tmp_path, pedal.toml() + 'name = "Logitech"\n')
    assert code == 0
    assert " NO " in listing and "'Logitech'" in listing and "optional" in listing


def test_an_absent_required_pedal_fails_the_check(tmp_path: Path) -> None:
    pedal = FakeInputDevices(tmp_path / "input")
    pedal.unplug()
    code, listing = _devices_with_pedal(
        tmp_path, pedal.toml() + 'name = "Logitech"\nrequired = true\n'
    )
    assert code == 1
    assert " NO " in listing and "optional" not in listing


def test_a_disabled_pedal_is_not_probed(tmp_path: Path) -> None:
    pedal = FakeInputDevices(tmp_path / "input")
    pedal.unplug()
    code, listing = _devices_with_pedal(
        tmp_path, pedal.toml() + 'name = "Logitech"\nrequired = true\nenabled = false\n'
    )
    assert code == 0
    assert "disabled in the rig config" in listing and " NO " not in listing


def test_devices_on_a_rig_that_is_not_here() -> None:
    result = runner.invoke(app, ["devices", "--rig", str(REPO / "config/rig.example.toml")])
    assert result.exit_code == 1
    assert "cannot open CAN bus 'can_leader_l'" in result.stdout
    assert "Traceback" not in result.output


def test_bad_rig_file_is_one_line(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text('name = "x"\nreference_camera = "nope"\n')
    result = runner.invoke(app, ["devices", "--rig", str(rig)])
    assert result.exit_code == 2
    assert result.stderr.strip().count("\n") == 0 and "reference_camera 'nope'" in result.stderr


def test_teleop_run_reports_timing_and_tracking() -> None:
    result = runner.invoke(
        app, ["teleop", "--rig", str(REPO / "config/rig.sim.toml"), "--duration", "1.5"]
    )
    assert result.exit_code == 0, result.output
    for expected in ("follower_left", "follower_right", "CAN buses", "unstamped",
                     "the motor simulator"):  # fmt: skip
        assert expected in result.stdout


def test_teleop_names_the_hypervisor_when_it_took_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    """Deadlines missed while the VM's steal time grew: the run says whose they were."""
    import dataclasses

    from raiden_platform.cli import devices_commands
    from raiden_platform.recording.teleop import Teleop

    measured = Teleop.loop_stats
    monkeypatch.setattr(devices_commands, "steal_since", lambda start: 0.25)

    def two_missed(self: Teleop) -> object:
        return dataclasses.replace(measured(self), missed_deadlines=2)

    monkeypatch.setattr(Teleop, "loop_stats", two_missed)
    result = runner.invoke(
        app, ["teleop", "--rig", str(REPO / "config/rig.sim.toml"), "--duration", "0.5"]
    )
    assert result.exit_code == 0, result.output
    assert "the hypervisor took 0.25 s of CPU" in " ".join(result.stdout.split())
