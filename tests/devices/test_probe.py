"""`probe_pedal` on a fake input device (tests/fakes/input_device.py): found and openable,
absent, not permitted, unplugged."""

from __future__ import annotations

import errno
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from raiden_platform.devices import probe
from raiden_platform.devices.config import SimCameraConfig
from raiden_platform.devices.probe import probe_pedal
from raiden_platform.errors import CameraError
from tests.fakes.input_device import FakeInputDevices


@pytest.fixture
def devices(tmp_path: Path) -> Iterator[FakeInputDevices]:
    fake = FakeInputDevices(tmp_path)
    yield fake
    fake.unplug()


def test_a_pedal_that_is_there_opens(devices: FakeInputDevices) -> None:
    result = probe_pedal(devices.config())
    assert result.reachable
    # The keyboard node, not the mouse node of the same name nor the built-in keyboard.
    assert result.detail == f"{devices.node} (PCsensor FootSwitch Keyboard) opens for reading"


def test_the_probe_leaves_the_device_closed(devices: FakeInputDevices) -> None:
    before = set(os.listdir("/proc/self/fd"))
    assert probe_pedal(devices.config()).reachable
    assert set(os.listdir("/proc/self/fd")) <= before


def test_an_absent_pedal_names_what_was_looked_for(devices: FakeInputDevices) -> None:
    result = probe_pedal(devices.config(name="Logitech"))
    assert not result.reachable
    assert "'Logitech'" in result.detail and str(devices.sysfs) in result.detail


def test_a_pedal_listed_with_other_keys_is_not_taken(devices: FakeInputDevices) -> None:
    # The right name but not the left pedal's code: e.g. a switch reprogrammed to other keys.
    result = probe_pedal(devices.config(left_code=2, middle_code=3, right_code=4))
    assert not result.reachable and "with key 2" in result.detail


def test_permission_denied_names_the_fix(
    devices: FakeInputDevices, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(path: object, flags: int, *args: object) -> int:
        # As root a chmod would not stop the open, so the refusal is injected.
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(probe.os, "open", refuse)
    result = probe_pedal(devices.config())
    assert not result.reachable
    assert "Permission denied" in result.detail and "udev rule" in result.detail


def test_a_listed_node_that_is_gone_is_not_reachable(devices: FakeInputDevices) -> None:
    # sysfs still lists it, but the /dev node went away (unplugged between the two reads).
    devices.unplug()
    devices.node.unlink()
    result = probe_pedal(devices.config())
    assert not result.reachable
    assert "No such file" in result.detail and "plugged in" in result.detail


def _sim_camera() -> SimCameraConfig:
    return SimCameraConfig(name="scene", role="scene", serial="sim-probe-1", width=160, height=120)


def test_a_simulated_camera_records_for_real() -> None:
    result = probe.probe_camera(_sim_camera())
    assert result.reachable, result.detail
    # How many of the frames grabbed the recorder wrote depends on timing: the first grabs
    # may return frames queued before the recording began (2 of 3 once, on a loaded
    # machine). What the probe vouches for is that the recorder wrote frames at all.
    recorded = re.fullmatch(r"simulated: its software device recorded (\d+) frames", result.detail)
    assert recorded and int(recorded[1]) >= 1, result.detail


def test_a_simulated_camera_whose_recorder_fails_is_not_reachable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from raiden_platform.devices.sim.camera import SimCamera

    def refuse(self: SimCamera, path: Path) -> None:
        raise CameraError(f"camera {self.name!r}: cannot record to {path}: no space", self.name)

    monkeypatch.setattr(SimCamera, "start_recording", refuse)
    result = probe.probe_camera(_sim_camera())
    assert not result.reachable and "cannot record" in result.detail


def test_a_simulated_camera_without_its_sdk_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    from raiden_platform.devices import factory

    def missing(*args: object, **kwargs: object) -> None:
        raise ImportError("No module named 'pyrealsense2'", name="pyrealsense2")

    monkeypatch.setattr(factory, "make_camera", missing)
    result = probe.probe_camera(_sim_camera())
    assert not result.reachable and result.detail == "SDK not installed (pyrealsense2)"
