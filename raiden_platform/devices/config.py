"""Configuration of one device: arms, cameras and the foot pedal. Frozen pydantic models,
discriminated by `type` for cameras; `raiden_platform.rig` composes them into a whole rig."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from raiden_platform.devices.dm_protocol import MotorModel
from raiden_platform.episode import YAM_JOINT_LOWER_RAD, YAM_JOINT_UPPER_RAD
from raiden_platform.kinematics.model_files import (
    DEFAULT_MODEL,
    LEADER_MODEL,
    check_model_name,
)

NAME_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
Six = tuple[float, float, float, float, float, float]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ArmRole(StrEnum):
    LEADER = "leader"
    FOLLOWER = "follower"


class Side(StrEnum):
    LEFT = "left"
    RIGHT = "right"


def gripper_fraction(position_rad: float, closed_rad: float, open_rad: float) -> float:
    """A gripper motor's position as the fraction open (0 closed .. 1 open), clipped: what
    the arms report and the sim cameras draw."""
    return min(max((position_rad - closed_rad) / (open_rad - closed_rad), 0.0), 1.0)


class ArmConfig(_Frozen):
    """One YAM arm on its own CAN bus: joint motors 1-6, and motor 7 (gripper) on a follower.
    A leader carries the teaching handle instead of a gripper."""

    name: str = Field(pattern=NAME_PATTERN)
    role: ArmRole
    side: Side
    #: python-can interface. The simulator answers on "sim_link" (from its own process, the
    #: default rig) or "virtual" (in this process; tests that inject faults use it).
    interface: str = "socketcan"
    channel: str = Field(min_length=1)
    bitrate: int = 1_000_000
    joint_motors: tuple[MotorModel, ...] = (
        MotorModel.DM4340, MotorModel.DM4340, MotorModel.DM4340,
        MotorModel.DM4310, MotorModel.DM4310, MotorModel.DM4310,
    )  # fmt: skip
    gripper_motor: MotorModel | None = None
    kp: Six = (80.0, 80.0, 80.0, 10.0, 10.0, 10.0)
    kd: Six = (5.0, 5.0, 5.0, 1.5, 1.5, 1.5)
    #: Damping a leader's motors get while a person moves them (i2rt's grav_comp_kd).
    leader_kd: Six = (0.1, 0.1, 0.1, 0.3, 0.05, 0.05)
    gripper_kp: float = 20.0
    gripper_kd: float = 0.5
    gripper_open_rad: float = 0.0
    gripper_closed_rad: float = -2.5
    joint_lower_rad: Six = YAM_JOINT_LOWER_RAD
    joint_upper_rad: Six = YAM_JOINT_UPPER_RAD
    limit_margin_rad: float = Field(default=0.05, ge=0)
    home_rad: Six = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    control_rate_hz: float = Field(default=250.0, gt=0, le=1000)
    reply_timeout_ms: float = Field(default=10.0, gt=0)
    #: Send all of a cycle's commands, then collect the replies (see DmMotorBus.command_all).
    pipelined: bool = True
    #: SCHED_FIFO priority of the bus thread when permitted (0 = normal scheduling).
    realtime_priority: int = Field(default=40, ge=0, le=99)
    #: The arm's MuJoCo model in yam-common (raiden_platform.kinematics). Left out: upstream's,
    #: "yam_4310_linear" for a follower, "yam_teaching_handle" for a leader.
    model: str = DEFAULT_MODEL

    @model_validator(mode="before")
    @classmethod
    def _default_model(cls, data: Any) -> Any:
        if isinstance(data, dict) and "model" not in data and data.get("role") == "leader":
            return {**data, "model": LEADER_MODEL}
        return data

    @model_validator(mode="after")
    def _check(self) -> Self:
        if len(self.joint_motors) != 6:
            raise ValueError(f"arm {self.name}: joint_motors needs 6 models")
        if self.role is ArmRole.LEADER and self.gripper_motor is not None:
            raise ValueError(f"arm {self.name}: a leader has a teaching handle, not a gripper")
        try:
            check_model_name(self.model)
        except ValueError as exc:
            raise ValueError(f"arm {self.name}: {exc}") from None
        for low, high, home in zip(
            self.joint_lower_rad, self.joint_upper_rad, self.home_rad, strict=True
        ):
            if not low + self.limit_margin_rad <= home <= high - self.limit_margin_rad:
                raise ValueError(f"arm {self.name}: home_rad {home} is outside the joint limits")
        return self

    @property
    def motor_ids(self) -> tuple[int, ...]:
        return (1, 2, 3, 4, 5, 6, 7) if self.gripper_motor else (1, 2, 3, 4, 5, 6)


class CameraRole(StrEnum):
    SCENE = "scene"
    LEFT_WRIST = "left_wrist"
    RIGHT_WRIST = "right_wrist"


class _CameraBase(_Frozen):
    name: str = Field(pattern=NAME_PATTERN)
    role: CameraRole
    serial: str = Field(min_length=1)
    width: int = Field(default=640, gt=0)
    height: int = Field(default=480, gt=0)
    fps: int = Field(default=30, gt=0, le=120)
    #: Mounted upside down: conversion rotates its images by 180 degrees.
    upside_down: bool = False


class SimCameraConfig(_CameraBase):
    """A simulated camera: a pyrealsense2 software device recorded by the SDK's recorder."""

    type: Literal["sim"] = "sim"
    clock_offset_ms: float = 0.0
    clock_drift_ppm: float = 0.0
    timestamp_jitter_us: float = Field(default=0.0, ge=0)
    drop_rate: float = Field(default=0.0, ge=0, lt=1)
    #: Shutters fire on a shared trigger (multiples of the period on host time), as cameras
    #: wired for hardware sync do; False lets each run free from its own start.
    trigger_sync: bool = True
    #: Sensor noise in colour and depth, so frames compress like a real camera's.
    sensor_noise: bool = False
    #: "geometric": a true 6-DoF camera (fixed, or on its follower's flange) seeing the table,
    #: a ChArUco board and the arms by projection (sim/projection.py); "planar": flat arms
    #: drawn over a fixed background, the cheaper scene of earlier versions.
    scene: Literal["geometric", "planar"] = "geometric"

    @model_validator(mode="after")
    def _fits_timecode(self) -> Self:
        # Every frame carries its true capture time as a drawn code (devices.timecode).
        blocks_per_row = self.width // 8
        rows = -(-80 // blocks_per_row) if blocks_per_row else 0
        if not rows or rows * 8 > self.height:
            raise ValueError(f"camera {self.name}: {self.width}x{self.height} is too small for "
                             "the simulated camera's timecode; use at least 160x120")  # fmt: skip
        return self


class RealSenseCameraConfig(_CameraBase):
    type: Literal["realsense"] = "realsense"


ZED_RESOLUTIONS = {
    (2208, 1242): "HD2K", (1920, 1080): "HD1080", (1920, 1200): "HD1200",
    (1280, 720): "HD720", (960, 600): "SVGA", (672, 376): "VGA",
}  # fmt: skip


class ZedCameraConfig(_CameraBase):
    type: Literal["zed"] = "zed"
    width: int = 1280  # HD720
    height: int = 720
    compression: Literal["H264", "H265", "LOSSLESS"] = "H264"
    #: Depth while recording. NONE keeps the GPU free; conversion computes depth from the SVO2.
    depth_mode: str = "NONE"

    @model_validator(mode="after")
    def _known_resolution(self) -> Self:
        if (self.width, self.height) not in ZED_RESOLUTIONS:
            sizes = ", ".join(f"{w}x{h}" for w, h in ZED_RESOLUTIONS)
            raise ValueError(f"camera {self.name}: a ZED records {sizes}, not "
                             f"{self.width}x{self.height}")  # fmt: skip
        return self

    @property
    def resolution(self) -> str:
        return ZED_RESOLUTIONS[(self.width, self.height)]


CameraConfig = Annotated[
    SimCameraConfig | RealSenseCameraConfig | ZedCameraConfig, Field(discriminator="type")
]


#: Linux's highest key code (KEY_MAX in input-event-codes.h).
KEY_MAX = 0x2FF


class PedalConfig(_Frozen):
    """A USB foot switch (e.g. PCsensor "FootSwitch Keyboard"), read as a Linux input device.
    Its three pedals send keyboard codes; the defaults are the PCsensor's factory A, B, C."""

    #: Part of the input device's name (/sys/class/input/event*/device/name).
    name: str = Field(default="FootSwitch", min_length=1)
    left_code: int = Field(default=30, ge=1, le=KEY_MAX)  # KEY_A
    middle_code: int = Field(default=48, ge=1, le=KEY_MAX)  # KEY_B
    right_code: int = Field(default=46, ge=1, le=KEY_MAX)  # KEY_C
    #: True: no pedal (or no permission) is an error instead of a warning.
    required: bool = False
    enabled: bool = True
    #: Take the device for ourselves, so its presses do not also type "a", "b", "c".
    grab: bool = True
    #: Where input devices are listed and opened; other roots serve tests and containers.
    sysfs_dir: Path = Path("/sys/class/input")
    device_dir: Path = Path("/dev/input")

    @model_validator(mode="after")
    def _distinct_codes(self) -> Self:
        codes = (self.left_code, self.middle_code, self.right_code)
        if len(set(codes)) != len(codes):
            raise ValueError(f"left_code, middle_code and right_code must differ, not {codes}")
        return self
