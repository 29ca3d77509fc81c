"""Cameras from their configs; each backend's SDK is imported only when one is made."""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.camera import Camera
from raiden_platform.devices.config import (
    CameraConfig,
    RealSenseCameraConfig,
    SimCameraConfig,
    ZedCameraConfig,
)

#: The simulated followers' joints (7 per arm, left first) at a host time (ns).
PoseSource = Callable[[int], npt.NDArray[np.float64]]


def make_camera(
    config: CameraConfig, *, seed: int = 0, pose_source: PoseSource | None = None
) -> Camera:
    match config:
        case SimCameraConfig():
            from raiden_platform.devices.sim.camera import SimCamera

            camera_seed = seed * 1000 + sum(config.serial.encode())
            scene = None
            if config.scene == "geometric":
                from raiden_platform.devices.sim.rig_scene import make_geometric_scene

                scene = functools.partial(
                    make_geometric_scene, name=config.name, role=config.role.value,
                    upside_down=config.upside_down, world_seed=seed, seed=camera_seed,
                    sensor_noise=config.sensor_noise,
                )  # fmt: skip
            return SimCamera(
                config.name,
                width=config.width,
                height=config.height,
                fps=config.fps,
                serial=config.serial,
                seed=camera_seed,
                clock_offset_ns=round(config.clock_offset_ms * 1e6),
                clock_drift_ppm=config.clock_drift_ppm,
                timestamp_jitter_ns=round(config.timestamp_jitter_us * 1e3),
                drop_rate=config.drop_rate,
                trigger_sync=config.trigger_sync,
                sensor_noise=config.sensor_noise,
                pose_source=pose_source,
                scene=scene,
            )
        case RealSenseCameraConfig():
            from raiden_platform.devices.realsense import RealSenseCamera

            return RealSenseCamera(
                config.name,
                serial=config.serial,
                width=config.width,
                height=config.height,
                fps=config.fps,
            )
        case ZedCameraConfig():
            from raiden_platform.devices.zed import ZedCamera

            return ZedCamera(
                config.name,
                serial=config.serial,
                resolution=config.resolution,
                fps=config.fps,
                compression=config.compression,
                depth_mode=config.depth_mode,
            )
    raise AssertionError(f"unhandled camera config {config!r}")
