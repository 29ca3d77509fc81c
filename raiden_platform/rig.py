"""A whole rig: its arms, cameras, the reference clock, teleoperation settings, the foot
pedal, and the simulator when the buses are virtual. Loaded from `config/<rig>.toml` and
validated."""

from __future__ import annotations

import tomllib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from raiden_platform.devices.config import (
    NAME_PATTERN,
    ArmConfig,
    ArmRole,
    CameraConfig,
    CameraRole,
    PedalConfig,
    Side,
)
from raiden_platform.errors import ConfigError

DEFAULT_RIG_FILE = Path("config/rig.sim.toml")
UNIQUE_CAMERA_ROLES = (CameraRole.LEFT_WRIST, CameraRole.RIGHT_WRIST)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class TeleopConfig(_Frozen):
    rate_hz: float = Field(default=100.0, gt=0, le=1000)
    #: Largest change of a follower joint command per tick (rad); 0.05 at 100 Hz is 5 rad/s.
    max_step_rad: float = Field(default=0.05, gt=0)
    #: Soft e-stop: hold the follower this long, then go home.
    soft_estop_hold_s: float = Field(default=2.0, ge=0)
    home_duration_s: float = Field(default=2.0, gt=0)


class SimulationConfig(_Frozen):
    seed: int = 0
    #: Extra reply latency of every simulated motor, to rehearse a slow bus.
    motor_latency_ms: float = Field(default=0.0, ge=0)


#: The buses the motor simulator answers on (see rig_devices.start_motor_simulator).
SIMULATED_INTERFACES = frozenset({"virtual", "sim_link"})


@dataclass(frozen=True, slots=True)
class ArmPair:
    """Derived from the validated arms, so a plain dataclass: building it must be cheap
    (the sim cameras' pose publishers ask for the followers 180 times a second)."""

    side: Side
    leader: ArmConfig
    follower: ArmConfig


class RigConfig(_Frozen):
    name: str = Field(pattern=NAME_PATTERN)
    #: The camera whose clock timestamps the robot data (a ZED if there is one).
    reference_camera: str
    arms: tuple[ArmConfig, ...] = ()
    cameras: tuple[CameraConfig, ...] = ()
    #: Run each camera in its own process, so SDK calls that hold the GIL cannot stall the
    #: 100 Hz loops (see devices/camera_process.py).
    cameras_in_own_process: bool = True
    #: The latest calibration result (JSON), snapshotted into every episode; optional.
    calibration_file: Path | None = None
    teleop: TeleopConfig = TeleopConfig()
    simulation: SimulationConfig = SimulationConfig()
    #: The foot pedal of `raiden record`, if the rig has a `[pedal]` table.
    pedal: PedalConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        names = Counter([a.name for a in self.arms] + [c.name for c in self.cameras])
        duplicates = sorted(n for n, count in names.items() if count > 1)
        if duplicates:
            raise ValueError(f"duplicate device name {duplicates[0]!r}")
        simulated = {a.interface for a in self.arms} & SIMULATED_INTERFACES
        if len(simulated) > 1:
            raise ValueError("simulated arms must all use one interface, virtual or sim_link")
        channels = Counter((a.interface, a.channel) for a in self.arms)
        shared = sorted(ch for (_, ch), count in channels.items() if count > 1)
        if shared:
            raise ValueError(f"two arms on CAN channel {shared[0]!r}: each arm needs its own bus")
        for role in UNIQUE_CAMERA_ROLES:
            holders = [c.name for c in self.cameras if c.role is role]
            if len(holders) > 1:
                raise ValueError(f"cameras {holders} all have role {role.value!r}; only one may")
        if self.reference_camera not in {c.name for c in self.cameras}:
            raise ValueError(f"reference_camera {self.reference_camera!r} is not a camera here")
        for side in Side:
            roles = Counter(a.role for a in self.arms if a.side is side)
            if roles[ArmRole.LEADER] > 1 or roles[ArmRole.FOLLOWER] > 1:
                raise ValueError(f"side {side.value!r} has more than one leader or follower")
            if roles[ArmRole.LEADER] != roles[ArmRole.FOLLOWER]:
                raise ValueError(f"side {side.value!r} needs both a leader and a follower")
        return self

    def pairs(self) -> list[ArmPair]:
        """Leader/follower pairs, left first."""
        out = []
        for side in Side:
            by_role = {a.role: a for a in self.arms if a.side is side}
            if by_role:
                out.append(ArmPair(side=side, leader=by_role[ArmRole.LEADER],
                                   follower=by_role[ArmRole.FOLLOWER]))  # fmt: skip
        return out

    @property
    def is_simulated(self) -> bool:
        return any(a.interface in SIMULATED_INTERFACES for a in self.arms) or any(
            c.type == "sim" for c in self.cameras
        )

    def describe(self) -> dict[str, Any]:
        """The resolved config, JSON-ready, for each episode's metadata."""
        return self.model_dump(mode="json")


def _where(location: tuple[int | str, ...], raw: dict[str, Any]) -> str:
    parts: list[str] = []
    node: Any = raw
    for part in location:
        if isinstance(part, int):
            name = node[part].get("name") if isinstance(node, list) and part < len(node) else None
            parts[-1] += f"[{part}]" + (f" ({name})" if isinstance(name, str) else "")
            node = node[part] if isinstance(node, list) and part < len(node) else None
        else:
            parts.append(part)
            node = node.get(part) if isinstance(node, dict) else None
    return ".".join(parts)


def parse_rig(raw: dict[str, Any], source: str = "rig config") -> RigConfig:
    try:
        return RigConfig.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        # Discriminated unions put the tag in the path; drop it to name the field a user wrote.
        location = tuple(p for p in first["loc"] if p not in ("sim", "realsense", "zed"))
        where = _where(location, raw)
        message = first["msg"].removeprefix("Value error, ")
        raise ConfigError(f"{source}: {where + ': ' if where else ''}{message}") from None


def resolve_rig_file(path: Path) -> Path:
    """`path` as given if it exists; a relative path not found from the working directory is
    also looked for in the repository's config/ (so `raiden record` works from anywhere in
    an editable install)."""
    if path.exists() or path.is_absolute():
        return path
    beside_package = Path(__file__).resolve().parents[1] / path
    if beside_package.exists():
        return beside_package
    by_name = Path(__file__).resolve().parents[1] / "config" / path.name
    return by_name if by_name.exists() else path


def load_rig(path: Path) -> RigConfig:
    """Read and validate a rig file; every problem is one ConfigError naming file and field."""
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"rig config {path} does not exist (see config/ for examples)") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read rig config {path}: {exc}") from None
    return parse_rig(raw, str(path))
