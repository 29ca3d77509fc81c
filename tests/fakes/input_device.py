"""A fake Linux input device for the foot pedal: a sysfs tree with `event*/device/name` (and a
key capability bitmap), and the event node as a FIFO the test writes `struct input_event`
records into, as the kernel's evdev does. Closing the writer is unplugging the pedal."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from raiden_platform.devices.config import PedalConfig
from raiden_platform.devices.foot_pedal import EV_KEY, INPUT_EVENT, KEY_DOWN, KEY_UP

EV_SYN, EV_MSC, MSC_SCAN = 0, 4, 4
KEY_A, KEY_B, KEY_C = 30, 48, 46


def key_bitmap(*codes: int, words: int = 12) -> str:
    """A sysfs capabilities/key line: 64-bit hex words, most significant first."""
    values = [0] * words
    for code in codes:
        values[code // 64] |= 1 << (code % 64)
    return " ".join(f"{v:x}" for v in reversed(values))


def event(kind: int, code: int, value: int) -> bytes:
    return INPUT_EVENT.pack(1_700_000_000, 123_456, kind, code, value)


def key(code: int, value: int) -> bytes:
    """What a USB keyboard reports for one key change: scan code, key, sync."""
    return event(EV_MSC, MSC_SCAN, 0x70004) + event(EV_KEY, code, value) + event(EV_SYN, 0, 0)


class FakeInputDevices:
    """/sys/class/input and /dev/input under `root`: a built-in keyboard (event1), the
    PCsensor's mouse interface (event3, same name, no keys) and its keyboard (event7, a FIFO)."""

    def __init__(self, root: Path, name: str = "PCsensor FootSwitch Keyboard") -> None:
        self.sysfs = root / "sys"
        self.dev = root / "dev"
        self.dev.mkdir(parents=True)
        self._device(1, "AT Translated Set 2 keyboard", key_bitmap(KEY_A, KEY_B, KEY_C))
        self._device(3, name.replace("Keyboard", "Mouse"), "0")
        self._device(7, name, key_bitmap(KEY_A, KEY_B, KEY_C))
        self.node = self.dev / "event7"
        os.mkfifo(self.node)
        # Read-write, so opening never blocks and the reader does not see end-of-file before
        # the test "unplugs" by closing it.
        self._fd: int | None = os.open(self.node, os.O_RDWR)

    def _device(self, number: int, name: str, keys: str) -> None:
        device = self.sysfs / f"event{number}" / "device"
        (device / "capabilities").mkdir(parents=True)
        (device / "name").write_text(name + "\n")
        (device / "capabilities" / "key").write_text(keys + "\n")

    def config(self, **overrides: Any) -> PedalConfig:
        return PedalConfig.model_validate(
            {"sysfs_dir": self.sysfs, "device_dir": self.dev, "grab": False, **overrides}
        )

    def toml(self) -> str:
        """A [pedal] table for a rig file pointing at this tree."""
        return (f'[pedal]\nsysfs_dir = "{self.sysfs}"\ndevice_dir = "{self.dev}"\n'
                "grab = false\n")  # fmt: skip

    def write(self, data: bytes) -> None:
        assert self._fd is not None, "unplugged"
        os.write(self._fd, data)

    def press(self, code: int) -> None:
        """Down and up, as a foot does."""
        self.write(key(code, KEY_DOWN) + key(code, KEY_UP))

    def unplug(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
