"""A USB foot switch (e.g. PCsensor "FootSwitch Keyboard") read as a Linux input device.

The switch is a keyboard to the kernel: it is found by name under /sys/class/input, and its
/dev/input/eventN node yields `struct input_event` records, read here in a daemon thread
without python-evdev. Each key-down of a configured code is reported as the pedal it belongs
to; what a pedal means (start, stop, verdict) is the recording controls' business.

The pedal is optional: absent, or not readable for lack of permission, it is one warning and
recording goes on without it, unless the rig config marks it `required`.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import select
import struct
import threading
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from types import TracebackType

from raiden_platform.devices.config import PedalConfig
from raiden_platform.errors import DeviceNotFoundError, UserError

logger = logging.getLogger(__name__)

#: `struct input_event` on 64-bit Linux: tv_sec, tv_usec, type, code, value (24 bytes).
INPUT_EVENT = struct.Struct("llHHi")
EV_KEY = 1
KEY_UP, KEY_DOWN, KEY_REPEAT = 0, 1, 2
#: _IOW('E', 0x90, int): exclusive access, so the presses do not also reach the terminal.
EVIOCGRAB = 0x40044590
#: Bits per word of a sysfs capability bitmap (an unsigned long).
_WORD_BITS = struct.calcsize("l") * 8


class Pedal(StrEnum):
    LEFT = "left"
    MIDDLE = "middle"
    RIGHT = "right"


def _has_key(device: Path, code: int) -> bool:
    """Whether the device can send `code`, from its key bitmap (hex words, most significant
    first). A device without the file is given the benefit of the doubt."""
    try:
        words = (device / "capabilities" / "key").read_text().split()
    except OSError:
        return True
    index = len(words) - 1 - code // _WORD_BITS
    return index >= 0 and bool(int(words[index], 16) >> (code % _WORD_BITS) & 1)


def find_pedal_device(config: PedalConfig) -> Path | None:
    """The event node of the first input device whose name contains `config.name` (case
    insensitive) and which can send the left pedal's code, or None. The code check matters:
    a PCsensor also shows up as a mouse device of the same name."""
    wanted = config.name.casefold()
    nodes = sorted(config.sysfs_dir.glob("event*"),
                   key=lambda p: int(p.name[5:]) if p.name[5:].isdigit() else -1)  # fmt: skip
    for node in nodes:
        try:
            name = (node / "device" / "name").read_text().strip()
        except OSError:
            continue
        if wanted in name.casefold() and _has_key(node / "device", config.left_code):
            logger.debug("foot pedal %r is %s", name, node.name)
            return config.device_dir / node.name
    return None


def udev_hint(config: PedalConfig) -> str:
    """How to let a user without root read the pedal (also shown by `raiden devices`)."""
    return (f'add the udev rule SUBSYSTEM=="input", ATTRS{{name}}=="*{config.name}*", '
            'MODE="0660", GROUP="input" and join group input (sudo usermod -aG input $USER, '
            "then log in again)")  # fmt: skip


class FootPedal:
    """Reads one opened event device; calls `on_press` (from its own thread) on each key-down
    of a configured code. Key-ups and autorepeats are ignored: a held pedal is one press."""

    def __init__(self, path: Path, fd: int, codes: dict[int, Pedal],
                 on_press: Callable[[Pedal], None]) -> None:  # fmt: skip
        self.path = path
        self.codes = codes
        self.on_press = on_press
        self._fd = fd
        # A pipe to wake the reader out of select() on close: no timeout polling.
        self._wake_r, self._wake_w = os.pipe()
        self._running = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foot-pedal", daemon=True)

    @property
    def is_running(self) -> bool:
        """False once closed or unplugged."""
        return self._running.is_set()

    def start(self) -> FootPedal:
        self._running.set()
        self._thread.start()
        return self

    def close(self) -> None:
        if self._wake_w < 0:
            return
        os.write(self._wake_w, b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        # Close the event node only after the reader left select(): closing it also ends the
        # grab, and a closed fd inside select() is undefined.
        for fd in (self._fd, self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_w = -1

    def __enter__(self) -> FootPedal:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()

    def _run(self) -> None:
        pending = b""
        try:
            while True:
                ready, _, _ = select.select([self._fd, self._wake_r], [], [])
                if self._wake_r in ready:
                    return
                try:
                    chunk = os.read(self._fd, INPUT_EVENT.size * 64)
                except BlockingIOError:
                    continue
                except OSError as exc:  # ENODEV: unplugged
                    self._lost(exc.strerror or str(exc))
                    return
                if not chunk:
                    self._lost("end of file")
                    return
                pending += chunk
                whole = len(pending) - len(pending) % INPUT_EVENT.size
                for _sec, _usec, kind, code, value in INPUT_EVENT.iter_unpack(pending[:whole]):
                    pedal = self.codes.get(code)
                    if kind == EV_KEY and value == KEY_DOWN and pedal is not None:
                        logger.debug("foot pedal: %s", pedal.value)
                        self.on_press(pedal)
                pending = pending[whole:]
        finally:
            self._running.clear()

    def _lost(self, reason: str) -> None:
        logger.warning("foot pedal %s is gone (%s); recording goes on with the handle "
                       "buttons and keys", self.path, reason)  # fmt: skip


def _grab(fd: int, path: Path) -> None:
    try:
        fcntl.ioctl(fd, EVIOCGRAB, 1)
    except OSError as exc:
        logger.warning("foot pedal %s: cannot take it for exclusive use (%s); its presses "
                       "also type a, b, c into the terminal", path, exc.strerror)  # fmt: skip


def open_foot_pedal(config: PedalConfig, on_press: Callable[[Pedal], None]) -> FootPedal | None:
    """The pedal, started, or None if it is disabled, absent or not readable (one warning).
    A `required` pedal raises instead: DeviceNotFoundError if absent, UserError if denied."""
    if not config.enabled:
        logger.info("foot pedal disabled in the rig config")
        return None
    path = find_pedal_device(config)
    if path is None:
        where = f"no input device named like {config.name!r} under {config.sysfs_dir}"
        if config.required:
            raise DeviceNotFoundError(f"foot pedal: {where}; plug it in, or set "
                                      "[pedal] required = false")  # fmt: skip
        logger.warning("foot pedal: %s; recording without it (plug it in, or set [pedal] "
                       "enabled = false to silence this)", where)  # fmt: skip
        return None
    try:
        # Non-blocking: the reader waits in select(), and a read never hangs after it.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        denied = exc.errno in (errno.EACCES, errno.EPERM)
        problem = f"foot pedal {path}: cannot open it ({exc.strerror})"
        fix = udev_hint(config) if denied else "check that it is plugged in"
        if config.required:
            error = UserError if denied else DeviceNotFoundError
            raise error(f"{problem}; to fix: {fix}") from exc
        logger.warning("%s; recording without it. To fix: %s", problem, fix)
        return None
    if config.grab:
        _grab(fd, path)
    codes = {config.left_code: Pedal.LEFT, config.middle_code: Pedal.MIDDLE,
             config.right_code: Pedal.RIGHT}  # fmt: skip
    logger.info("foot pedal %s opened", path)
    return FootPedal(path, fd, codes, on_press).start()
