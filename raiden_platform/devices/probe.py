"""Is each configured device there? Harmless checks only: motors are pinged with a refresh
request (which commands nothing), real cameras are looked up by serial without opening them,
a simulated camera makes its software device and records a few frames with the SDK's recorder
into a temp file (what `raiden record` will do with it), and the foot pedal's input device is
opened for reading and closed again, without grabbing it."""

from __future__ import annotations

import errno
import logging
import os
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.config import (
    ArmConfig,
    ArmRole,
    CameraConfig,
    PedalConfig,
    RealSenseCameraConfig,
    SimCameraConfig,
    ZedCameraConfig,
)
from raiden_platform.devices.dm_bus import DmMotorBus
from raiden_platform.devices.foot_pedal import find_pedal_device, udev_hint
from raiden_platform.errors import RaidenError


@dataclass(frozen=True, slots=True)
class Probe:
    device: str
    reachable: bool
    detail: str


def probe_arm(config: ArmConfig) -> Probe:
    models = list(config.joint_motors) + ([config.gripper_motor] if config.gripper_motor else [])
    try:
        with DmMotorBus(config.channel, interface=config.interface, bitrate=config.bitrate,
                        reply_timeout_s=config.reply_timeout_ms / 1000) as bus:  # fmt: skip
            states: Counter[str] = Counter()
            for motor_id, model in zip(config.motor_ids, models, strict=True):
                feedback = bus.refresh(motor_id, dm.MOTOR_LIMITS[model])
                states[dm.describe_status(feedback.status)] += 1
            handle = ", handle answers" if config.role is ArmRole.LEADER else ""
            if handle:
                bus.poll_handle()
    except RaidenError as exc:
        return Probe(config.name, False, str(exc))
    summary = ", ".join(f"{n} {state}" for state, n in sorted(states.items()))
    return Probe(config.name, True, f"{len(models)} motors answer ({summary}){handle}")


def probe_camera(config: CameraConfig) -> Probe:
    match config:
        case SimCameraConfig():
            return _probe_sim_camera(config)
        case RealSenseCameraConfig():
            return _by_serial(config.name, config.serial, _realsense_serials)
        case ZedCameraConfig():
            return _by_serial(config.name, config.serial, _zed_serials)
    raise AssertionError(f"unhandled camera config {config!r}")


def probe_pedal(config: PedalConfig) -> Probe:
    """Whether an enabled pedal's input device is listed and this user may open it: the two
    things `raiden record` needs. Whether it sends presses only a foot can tell."""
    path = find_pedal_device(config)
    if path is None:
        return Probe("foot pedal", False, f"no input device named like {config.name!r} "
                     f"(with key {config.left_code}) under {config.sysfs_dir}")  # fmt: skip
    try:
        name = (config.sysfs_dir / path.name / "device" / "name").read_text().strip()
    except OSError:
        name = "?"
    try:
        # Non-blocking, as the reader opens it: an open must not wait for a press.
        os.close(os.open(path, os.O_RDONLY | os.O_NONBLOCK))
    except OSError as exc:
        fix = (udev_hint(config) if exc.errno in (errno.EACCES, errno.EPERM)
               else "check that it is plugged in")  # fmt: skip
        return Probe("foot pedal", False, f"{path} ({name}): cannot open it ({exc.strerror}); "
                     f"to fix: {fix}")  # fmt: skip
    return Probe("foot pedal", True, f"{path} ({name}) opens for reading")


#: Frames a simulated camera must record for the probe, and how long it may take.
SIM_PROBE_FRAMES = 3
SIM_PROBE_TIMEOUT_S = 5.0


def _probe_sim_camera(config: SimCameraConfig) -> Probe:
    """Make the camera's pyrealsense2 software device and the SDK's recorder on it, record a
    few frames into a temp file and close it again."""
    from raiden_platform.devices.factory import make_camera

    try:
        camera = make_camera(config)
    except ImportError as exc:
        return Probe(config.name, False, f"SDK not installed ({exc.name or exc})")
    try:
        # The camera's own INFO lines (open, recording to a temp file) are not news here.
        with _quiet(logging.getLogger(type(camera).__module__)), \
                tempfile.TemporaryDirectory(prefix="raiden-probe-") as scratch:  # fmt: skip
            camera.open()
            try:
                camera.start_recording(Path(scratch) / f"probe{camera.recording_extension}")
                deadline = time.monotonic() + SIM_PROBE_TIMEOUT_S
                got = 0
                while got < SIM_PROBE_FRAMES and time.monotonic() < deadline:
                    got += camera.grab(timeout_s=1.0) is not None
                summary = camera.stop_recording()
            finally:
                camera.close()
    except RaidenError as exc:
        return Probe(config.name, False, str(exc))
    if summary.frames == 0:
        return Probe(config.name, False, f"simulated: its recorder wrote no frame in "
                     f"{SIM_PROBE_TIMEOUT_S:g} s")  # fmt: skip
    return Probe(config.name, True, f"simulated: its software device recorded {summary.frames} "
                 "frames")  # fmt: skip


@contextmanager
def _quiet(logger: logging.Logger) -> Iterator[None]:
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        logger.setLevel(level)


def _by_serial(name: str, serial: str, list_serials: Callable[[], list[str]]) -> Probe:
    try:
        serials = list_serials()
    except ImportError as exc:
        return Probe(name, False, f"SDK not installed ({exc.name or exc})")
    if serial in serials:
        return Probe(name, True, f"serial {serial} connected")
    present = ", ".join(serials) or "none"
    return Probe(name, False, f"serial {serial} not connected (connected: {present})")


def _realsense_serials() -> list[str]:
    import pyrealsense2 as rs

    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().devices]


def _zed_serials() -> list[str]:
    import pyzed.sl as sl

    return [str(d.serial_number) for d in sl.Camera.get_device_list()]
