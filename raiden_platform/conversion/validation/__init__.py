"""Validation of a converted episode: named checks against thresholds from config.

    report = validate_episode(raw_dir, processed_dir, ValidationThresholds())
    report.passed        # no failed `error` check: the episode may be uploaded
    report.to_json()     # {"passed": ..., "checks": [CheckResult.to_json(), ...]}

Each check gives passed/failed, the measured value, the threshold and a message (the rows of
the `validation_checks` table). A failed `error` check blocks upload; a `warning` does not.
Severities default per check (`DEFAULT_SEVERITY`) and can be overridden by name. A check whose
input is missing or corrupt fails as an `error` naming the file: validation never raises for
bad data. The checks live in `checks` (data), `pose_checks` (poses, calibration) and
`integrity` (files); what they expect on disk is in `inputs`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from raiden_platform.conversion.thresholds import CHECK_NAMES as CHECK_NAMES
from raiden_platform.conversion.thresholds import DEFAULT_SEVERITY as DEFAULT_SEVERITY
from raiden_platform.conversion.thresholds import SEVERITIES as SEVERITIES
from raiden_platform.conversion.thresholds import ValidationThresholds as ValidationThresholds
from raiden_platform.conversion.validation import checks as data
from raiden_platform.conversion.validation import integrity as files
from raiden_platform.conversion.validation import pose_checks as poses
from raiden_platform.conversion.validation.checks import Finding, JointLimits, Severity
from raiden_platform.conversion.validation.inputs import EpisodeInputs, InputError

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class CheckResult:
    name: str
    passed: bool
    severity: Severity
    measured_value: float | None
    threshold: float | None
    message: str

    @property
    def is_blocking(self) -> bool:
        return not self.passed and self.severity == "error"

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "passed": self.passed, "severity": self.severity,
                "measured_value": self.measured_value, "threshold": self.threshold,
                "message": self.message}  # fmt: skip

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> CheckResult:
        severity = value["severity"]
        if severity not in SEVERITIES:
            raise ValueError(f"check {value['name']!r}: unknown severity {severity!r}")
        return cls(name=str(value["name"]), passed=bool(value["passed"]), severity=severity,
                   measured_value=_optional_float(value.get("measured_value")),
                   threshold=_optional_float(value.get("threshold")),
                   message=str(value.get("message", "")))  # fmt: skip


@dataclass(frozen=True, slots=True)
class ValidationReport:
    checks: tuple[CheckResult, ...]

    @property
    def blocking(self) -> list[CheckResult]:
        """Failed `error` checks: any of them blocks upload."""
        return [check for check in self.checks if check.is_blocking]

    @property
    def warnings(self) -> list[CheckResult]:
        return [check for check in self.checks if not check.passed and check.severity == "warning"]

    @property
    def passed(self) -> bool:
        return not self.blocking

    def result(self, name: str) -> CheckResult:
        for check in self.checks:
            if check.name == name:
                return check
        raise KeyError(name)

    def summary(self) -> str:
        """One line: "validation failed: 17 checks, 1 blocking (sync_error_p99_ms), 0 warnings"."""
        blocking, warnings = self.blocking, self.warnings
        parts = [f"validation {'passed' if self.passed else 'failed'}: {len(self.checks)} checks",
                 _names(blocking, "blocking"),
                 _names(warnings, "warning" if len(warnings) == 1 else "warnings")]  # fmt: skip
        return ", ".join(parts)

    def to_json(self) -> dict[str, Any]:
        return {"passed": self.passed, "checks": [check.to_json() for check in self.checks]}

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> ValidationReport:
        return cls(tuple(CheckResult.from_json(check) for check in value["checks"]))


def _names(checks: list[CheckResult], label: str) -> str:
    listed = f" ({', '.join(check.name for check in checks)})" if checks else ""
    return f"{len(checks)} {label}{listed}"


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _finite_or_none(value: float | None) -> float | None:
    # The value goes to JSON and SQL, where NaN and inf do not survive.
    return None if value is None or not math.isfinite(value) else float(value)


def _limits_argument(
    joint_limits: Mapping[str, tuple[Sequence[float], Sequence[float]]],
) -> dict[str, tuple[list[float], list[float]]]:
    limits = {}
    for arm, (lower, upper) in joint_limits.items():
        if len(lower) != len(upper):
            raise ValueError(f"joint_limits[{arm!r}]: {len(lower)} lower, {len(upper)} upper")
        limits[arm] = ([float(v) for v in lower], [float(v) for v in upper])
    return limits


def validate_episode(
    raw_dir: Path,
    processed_dir: Path,
    thresholds: ValidationThresholds,
    *,
    joint_limits: dict[str, tuple[list[float], list[float]]] | None = None,
    hash_threads: int = 4,
) -> ValidationReport:
    """Run every check on `processed_dir` (and the raw episode it came from). `joint_limits`
    (per arm, lower and upper in rad) replaces the limits in the processed metadata.json."""
    inputs = EpisodeInputs(Path(raw_dir), Path(processed_dir))
    given = _limits_argument(joint_limits) if joint_limits is not None else None
    t, margin = thresholds, thresholds.joint_limit_margin_rad

    def limits() -> JointLimits:
        return given if given is not None else data.joint_limits_from_metadata(inputs)

    runs: dict[str, Callable[[], Finding]] = {
        "frame_counts_equal": lambda: data.check_frame_counts(inputs),
        "dropped_frames": lambda: data.check_dropped_frames(
            inputs, t.max_dropped_frames_per_camera),
        "sync_error_p99_ms": lambda: data.check_sync_p99(inputs, t.sync_error_p99_ms),
        "sync_error_max_ms": lambda: data.check_sync_max(inputs, t.sync_error_max_period_fraction),
        "robot_rate_hz": lambda: data.check_robot_rate(inputs, t.min_robot_hz),
        "joint_coverage": lambda: data.check_joint_coverage(
            inputs, t.min_joint_coverage, round(t.max_robot_gap_ms * 1e6)),
        "finite_values": lambda: data.check_finite(inputs),
        "joint_limits": lambda: data.check_joint_limits(inputs, limits(), margin),
        "fk_valid": lambda: poses.check_kinematics(inputs, t.fk_joint_tolerance_rad),
        "calibration_present": lambda: poses.check_calibration_present(
            inputs, t.extrinsics_cameras),
        "calibration_age_days": lambda: poses.check_calibration_age(
            inputs, t.max_calibration_age_days),
        "depth_valid_ratio": lambda: data.check_depth_valid(
            inputs, t.min_depth_valid_ratio, t.depth_samples_per_camera),
        "timestamps_monotonic": lambda: data.check_monotonic(inputs),
        "raw_manifest": lambda: files.check_manifest(inputs.raw_dir, hash_threads,
                                                     inputs.files_dir),
        "processed_manifest": lambda: files.check_manifest(inputs.processed_dir, hash_threads),
        "source_manifest": lambda: files.check_source_manifest(inputs),
        "container_integrity": lambda: files.check_containers(inputs),
    }  # fmt: skip
    assert tuple(runs) == CHECK_NAMES  # a new check needs its default severity too
    report = ValidationReport(tuple(_run(name, run, thresholds) for name, run in runs.items()))
    logger.debug("validated %s: %s", processed_dir, report.summary())
    return report


def _run(name: str, run: Callable[[], Finding], thresholds: ValidationThresholds) -> CheckResult:
    override = thresholds.severity.get(name)
    try:
        finding = run()
    except InputError as exc:  # only input trouble becomes a result; a bug still raises
        return CheckResult(name, False, override or "error", None, None,
                           f"not checked: {exc}")  # fmt: skip
    severity = override or finding.severity or DEFAULT_SEVERITY[name]
    return CheckResult(name, finding.passed, severity, _finite_or_none(finding.measured_value),
                       _finite_or_none(finding.threshold), finding.message)  # fmt: skip
