"""The foot pedal on a fake input device (tests/fakes/input_device.py): discovery by name,
which events count as presses, and what happens when it is absent, denied or unplugged."""

from __future__ import annotations

import errno
import logging
import queue
import struct
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from raiden_platform.devices import foot_pedal
from raiden_platform.devices.foot_pedal import (
    EV_KEY,
    EVIOCGRAB,
    INPUT_EVENT,
    KEY_DOWN,
    KEY_REPEAT,
    KEY_UP,
    FootPedal,
    Pedal,
    find_pedal_device,
    open_foot_pedal,
)
from raiden_platform.errors import ConfigError, DeviceNotFoundError, UserError
from raiden_platform.rig import parse_rig
from tests.fakes.input_device import KEY_A, KEY_B, KEY_C, FakeInputDevices, event, key

REPO = Path(__file__).resolve().parents[2]
EV_ABS = 3


@pytest.fixture
def devices(tmp_path: Path) -> Iterator[FakeInputDevices]:
    fake = FakeInputDevices(tmp_path)
    yield fake
    fake.unplug()


@pytest.fixture
def presses() -> queue.Queue[Pedal]:
    return queue.Queue()


@pytest.fixture
def opened(devices: FakeInputDevices, presses: queue.Queue[Pedal]) -> Iterator[FootPedal]:
    pedal = open_foot_pedal(devices.config(), presses.put)
    assert pedal is not None
    with pedal:
        yield pedal


def _until(condition: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_the_kernel_record_is_24_bytes() -> None:
    assert INPUT_EVENT.size == 24 == struct.calcsize("llHHi")


def test_found_by_name_skipping_the_mouse_interface(devices: FakeInputDevices) -> None:
    # event3 is named "PCsensor FootSwitch Mouse" but cannot send KEY_A; event1 sends keys but
    # has another name.
    assert find_pedal_device(devices.config()) == devices.dev / "event7"
    assert find_pedal_device(devices.config(name="footswitch keyboard")) == devices.node
    assert find_pedal_device(devices.config(name="AT Translated")) == devices.dev / "event1"
    assert find_pedal_device(devices.config(name="Mouse")) is None
    assert find_pedal_device(devices.config(name="Logitech")) is None


def test_only_key_downs_of_configured_codes_are_presses(
    devices: FakeInputDevices, opened: FootPedal, presses: queue.Queue[Pedal]
) -> None:
    devices.write(
        key(KEY_A, KEY_DOWN)
        + key(KEY_A, KEY_REPEAT)  # held: one press, not many
        + key(KEY_A, KEY_REPEAT)
        + key(KEY_A, KEY_UP)
        + key(31, KEY_DOWN)  # KEY_S: not a pedal code
        + event(EV_ABS, KEY_B, KEY_DOWN)  # the right code, but not a key event
        + key(KEY_B, KEY_DOWN)
        + key(KEY_B, KEY_UP)
    )
    devices.press(KEY_C)
    # The reader handles events in order, so once the last press is here, every earlier one
    # has been decided on.
    got = [presses.get(timeout=5) for _ in range(3)]
    assert got == [Pedal.LEFT, Pedal.MIDDLE, Pedal.RIGHT]
    assert presses.empty() and opened.is_running


def test_codes_are_configurable(devices: FakeInputDevices, presses: queue.Queue[Pedal]) -> None:
    config = devices.config(left_code=KEY_C, middle_code=KEY_A, right_code=KEY_B)
    with open_foot_pedal(config, presses.put) as pedal:
        assert pedal is not None
        for code in (KEY_A, KEY_B, KEY_C):
            devices.press(code)
        assert [presses.get(timeout=5) for _ in range(3)] == [
            Pedal.MIDDLE, Pedal.RIGHT, Pedal.LEFT,
        ]  # fmt: skip


def test_an_event_split_across_reads_is_reassembled(
    devices: FakeInputDevices, opened: FootPedal, presses: queue.Queue[Pedal]
) -> None:
    record = event(EV_KEY, KEY_B, KEY_DOWN)
    devices.write(record[:10])
    time.sleep(0.1)  # let the reader take the first part alone
    assert presses.empty()
    devices.write(record[10:])
    assert presses.get(timeout=5) is Pedal.MIDDLE


def test_an_absent_pedal_is_one_warning_and_none(
    devices: FakeInputDevices, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING):
        assert open_foot_pedal(devices.config(name="Logitech"), lambda pedal: None) is None
    [warning] = _warnings(caplog)
    assert "'Logitech'" in warning and "recording without it" in warning
    assert "\n" not in warning


def test_a_required_pedal_that_is_absent_is_an_error(devices: FakeInputDevices) -> None:
    with pytest.raises(DeviceNotFoundError) as info:
        open_foot_pedal(devices.config(name="Logitech", required=True), lambda pedal: None)
    message = str(info.value)
    assert "\n" not in message and "'Logitech'" in message and "required = false" in message


def test_a_disabled_pedal_is_not_looked_for(
    devices: FakeInputDevices, caplog: pytest.LogCaptureFixture
) -> None:
    config = devices.config(enabled=False, required=True)
    with caplog.at_level(logging.WARNING):
        assert open_foot_pedal(config, lambda pedal: None) is None
    assert _warnings(caplog) == []


def _deny(monkeypatch: pytest.MonkeyPatch) -> None:
    # As root a chmod would not stop the open, so the refusal is injected.
    def refuse(path: Any, flags: int, *args: Any) -> int:
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(foot_pedal.os, "open", refuse)


def test_permission_denied_is_one_warning_naming_the_fix(
    devices: FakeInputDevices, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    _deny(monkeypatch)
    with caplog.at_level(logging.WARNING):
        assert open_foot_pedal(devices.config(), lambda pedal: None) is None
    [warning] = _warnings(caplog)
    assert str(devices.node) in warning and "Permission denied" in warning
    assert 'ATTRS{name}=="*FootSwitch*"' in warning and "group input" in warning
    assert "\n" not in warning


def test_permission_denied_on_a_required_pedal_is_an_error(
    devices: FakeInputDevices, monkeypatch: pytest.MonkeyPatch
) -> None:
    _deny(monkeypatch)
    with pytest.raises(UserError, match="udev rule"):
        open_foot_pedal(devices.config(required=True), lambda pedal: None)


def test_unplugging_ends_the_reader_with_a_warning(
    devices: FakeInputDevices,
    opened: FootPedal,
    presses: queue.Queue[Pedal],
    caplog: pytest.LogCaptureFixture,
) -> None:
    devices.press(KEY_A)
    assert presses.get(timeout=5) is Pedal.LEFT
    with caplog.at_level(logging.WARNING):
        devices.unplug()
        _until(lambda: not opened.is_running)
    [warning] = _warnings(caplog)
    assert "is gone" in warning and str(devices.node) in warning


def test_close_stops_the_reader_without_input(devices: FakeInputDevices) -> None:
    pedal = open_foot_pedal(devices.config(), lambda p: None)
    assert pedal is not None and pedal.is_running
    started = time.monotonic()
    pedal.close()
    assert not pedal.is_running and time.monotonic() - started < 1.0
    pedal.close()  # twice is harmless


def test_the_pedal_is_grabbed_when_asked(
    devices: FakeInputDevices, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    calls: list[tuple[int, int]] = []
    monkeypatch.setattr(foot_pedal.fcntl, "ioctl",
                        lambda fd, request, arg: calls.append((request, arg)))  # fmt: skip
    with caplog.at_level(logging.WARNING), open_foot_pedal(devices.config(grab=True),
                                                           lambda p: None):  # fmt: skip
        pass
    assert calls == [(EVIOCGRAB, 1)] and _warnings(caplog) == []


def test_a_pedal_that_cannot_be_grabbed_still_works(
    devices: FakeInputDevices, presses: queue.Queue[Pedal], caplog: pytest.LogCaptureFixture
) -> None:
    # A FIFO is not an input device: EVIOCGRAB fails as it would on a busy or odd device.
    with caplog.at_level(logging.WARNING):
        pedal = open_foot_pedal(devices.config(grab=True), presses.put)
    assert pedal is not None
    with pedal:
        [warning] = _warnings(caplog)
        assert "exclusive use" in warning
        devices.press(KEY_B)
        assert presses.get(timeout=5) is Pedal.MIDDLE


# --- the [pedal] table of a rig file ---


@pytest.fixture
def raw() -> dict[str, Any]:
    return tomllib.loads((REPO / "config" / "rig.sim.toml").read_text())


def _error(raw: dict[str, Any]) -> str:
    with pytest.raises(ConfigError) as info:
        parse_rig(raw, "rig.toml")
    return str(info.value)


def test_rig_files_and_their_pedal(raw: dict[str, Any]) -> None:
    assert parse_rig(raw).pedal is None  # the simulated rig has keys and simulated buttons
    raw["pedal"] = {}
    pedal = parse_rig(raw).pedal
    assert pedal is not None
    assert (pedal.name, pedal.left_code, pedal.middle_code, pedal.right_code) == (
        "FootSwitch", 30, 48, 46,
    )  # fmt: skip
    assert pedal.enabled and pedal.grab and not pedal.required
    example = tomllib.loads((REPO / "config" / "rig.example.toml").read_text())
    assert parse_rig(example).pedal == pedal
    assert parse_rig(raw).describe()["pedal"]["sysfs_dir"] == "/sys/class/input"


@pytest.mark.parametrize(
    ("pedal", "expected"),
    [
        ({"requird": True}, "rig.toml: pedal.requird: Extra inputs are not permitted"),
        ({"left_code": 0}, "rig.toml: pedal.left_code: Input should be greater than or equal to 1"),
        ({"right_code": 1000}, "rig.toml: pedal.right_code: Input should be less than or equal"),
        ({"name": ""}, "rig.toml: pedal.name: String should have at least 1 character"),
        ({"middle_code": 30}, "rig.toml: pedal: left_code, middle_code and right_code must differ"),
        ({"required": "maybe"}, "rig.toml: pedal.required: Input should be a valid boolean"),
    ],
)
def test_pedal_config_errors_name_the_field(
    raw: dict[str, Any], pedal: dict[str, Any], expected: str
) -> None:
    raw["pedal"] = pedal
    message = _error(raw)
    assert message.startswith(expected) and "\n" not in message
