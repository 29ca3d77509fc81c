"""The `[validation]` thresholds and the names of the checks, apart from the checks
themselves, so loading the settings does not load the validation code (numpy and the
readers): `raiden status` never validates anything."""

# No `from __future__ import annotations`: pydantic would evaluate every annotation string
# when it builds the model, and `raiden status` builds this one.
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Severity = Literal["error", "warning"]

#: Every check, in report order, with the severity of its failure unless overridden.
DEFAULT_SEVERITY: dict[str, Severity] = {
    "frame_counts_equal": "error",
    "dropped_frames": "error",
    "sync_error_p99_ms": "error",
    "sync_error_max_ms": "error",
    "robot_rate_hz": "error",
    "joint_coverage": "error",
    "finite_values": "error",
    "joint_limits": "error",
    "fk_valid": "error",
    "calibration_present": "warning",
    "calibration_age_days": "warning",
    "depth_valid_ratio": "warning",
    "timestamps_monotonic": "error",
    "raw_manifest": "error",
    "processed_manifest": "error",
    "source_manifest": "error",
    "container_integrity": "error",
}
CHECK_NAMES = tuple(DEFAULT_SEVERITY)
SEVERITIES: tuple[Severity, ...] = ("error", "warning")


class ValidationThresholds(BaseModel):
    """The `[validation]` section of the settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: Grid slots one camera may miss (sync's "missing" count).
    max_dropped_frames_per_camera: int = Field(default=3, ge=0)
    sync_error_p99_ms: float = Field(default=5.0, gt=0)
    #: The largest |sync error|, as a fraction of the frame period (0.5: 16.7 ms at 30 fps).
    sync_error_max_period_fraction: float = Field(default=0.5, gt=0)
    min_robot_hz: float = Field(default=95.0, ge=0)
    #: Fraction of the camera window with robot samples around it (no gap over max_robot_gap_ms).
    min_joint_coverage: float = Field(default=0.99, ge=0, le=1)
    max_robot_gap_ms: float = Field(default=50.0, gt=0)
    #: How far a measured joint may stray beyond its limit (encoder noise, overshoot).
    joint_limit_margin_rad: float = Field(default=0.05, ge=0)
    #: How far outside its bounds (the wider of its MuJoCo model's range and the rig's
    #: limits) a joint may be before its pose is an error.
    fk_joint_tolerance_rad: float = Field(default=0.15, ge=0)
    #: Cameras whose extrinsics must be calibrated ("*": all). An episode that carries a
    #: calibration asks for all of its cameras.
    extrinsics_cameras: tuple[str, ...] = ()
    #: A calibration older than this when the episode was recorded is a warning.
    max_calibration_age_days: float = Field(default=30.0, gt=0)
    min_depth_valid_ratio: float = Field(default=0.5, ge=0, le=1)
    depth_samples_per_camera: int = Field(default=5, ge=1)
    #: Check name -> "error" | "warning", replacing DEFAULT_SEVERITY for that check.
    severity: dict[str, Severity] = Field(default_factory=dict)

    @field_validator("severity")
    @classmethod
    def _known_checks(cls, value: dict[str, Severity]) -> dict[str, Severity]:
        unknown = sorted(set(value) - set(CHECK_NAMES))
        if unknown:
            raise ValueError(f"unknown checks {unknown}; known: {', '.join(CHECK_NAMES)}")
        return value
