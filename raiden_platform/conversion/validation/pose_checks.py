"""The checks of an episode's poses and calibration: the calibration covers every camera whose
extrinsics are asked for, it is not too old, and forward kinematics is finite on joints
inside the arm model's limits. Same contract as `checks`: a `Finding`, or `InputError`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout
from raiden_platform.conversion.validation.checks import Finding
from raiden_platform.conversion.validation.inputs import (
    EpisodeInputs,
    InputError,
    load_json,
    load_npy,
    lookup,
)
from raiden_platform.errors import ConfigError

ALL_CAMERAS = "*"


def _calibration(inputs: EpisodeInputs) -> dict[str, Any] | None:
    """metadata.json's calibration summary; None from a converter before poses (1.3)."""
    value = inputs.metadata.get().get("calibration")
    return value if isinstance(value, dict) else None


def check_calibration_present(inputs: EpisodeInputs, asked: Sequence[str]) -> Finding:
    """Every camera in `asked` ("*": all), and every camera at all when the episode carries a
    calibration (usable or not), has calibrated extrinsics in cameras.json."""
    summary = _calibration(inputs)
    wanted = list(inputs.cameras) if ALL_CAMERAS in asked else [c for c in asked]
    if summary is not None and (summary.get("calibrated") or summary.get("snapshot")):
        wanted = list(inputs.cameras)  # the rig has a calibration: it covers every camera
    if not wanted:
        return Finding(True, 0.0, 0.0, "no camera's extrinsics asked for, and the episode "
                       "carries no calibration")  # fmt: skip
    path = inputs.processed_dir / layout.CAMERAS_FILE
    entries = lookup(load_json(path), "cameras")
    if not isinstance(entries, list):
        raise InputError(path, "'cameras' is not a list")
    by_name = {e.get("name"): e.get("extrinsics") for e in entries if isinstance(e, dict)}
    missing = {}
    for camera in wanted:
        extrinsics = by_name.get(camera)
        if not isinstance(extrinsics, dict) or not extrinsics.get("calibrated"):
            reason = extrinsics.get("reason") if isinstance(extrinsics, dict) else None
            missing[camera] = str(reason or f"no extrinsics in {layout.CAMERAS_FILE}")
    if not missing:
        return Finding(True, 0.0, 0.0, f"calibrated extrinsics for {', '.join(wanted)}")
    listed = "; ".join(f"{camera}: {reason}" for camera, reason in missing.items())
    return Finding(False, float(len(missing)), 0.0,
                   f"{len(missing)} of {len(wanted)} cameras uncalibrated ({listed})")  # fmt: skip


def check_calibration_age(inputs: EpisodeInputs, max_days: float) -> Finding:
    """Days between the calibration and the episode's recording, at most `max_days`."""
    summary = _calibration(inputs)
    if summary is None or not summary.get("calibrated"):
        return Finding(True, None, max_days, "no calibration: nothing to age")
    age = summary.get("age_days")
    if isinstance(age, bool) or not isinstance(age, int | float):
        raise InputError(inputs.metadata.path, f"calibration.age_days is not a number: {age!r}")
    passed = age <= max_days
    return Finding(passed, float(age), max_days,
                   f"calibration of {summary.get('calibrated_at')} was {age:.1f} days old when "
                   f"the episode was recorded ({'within' if passed else 'over'} "
                   f"{max_days:g} days)")  # fmt: skip


def _nested_limits(inputs: EpisodeInputs, arm: str) -> Any:
    limits = inputs.metadata.get().get("joint_limits")
    return limits.get(arm) if isinstance(limits, dict) else None


def _arrays(inputs: EpisodeInputs, keys: Sequence[str]) -> dict[str, npt.NDArray[Any]]:
    arrays = inputs.lowdim_arrays()
    missing = [key for key in keys if key not in arrays]
    if missing:
        raise InputError(inputs.lowdim.path, f"no {missing[0]!r} array")
    return {key: inputs.lowdim_array(key).astype(np.float64) for key in keys}


def _bounds(model_ranges: npt.NDArray[np.float64], configured: Any) -> npt.NDArray[np.float64]:
    """The wider of the model's ranges and the rig's configured limits (where a real arm may
    legitimately go past the MJCF's range, its pose is still the model's geometry)."""
    try:
        low = np.array(configured["lower"][:6], dtype=np.float64)
        high = np.array(configured["upper"][:6], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return model_ranges
    if low.shape != (6,) or high.shape != (6,):
        return model_ranges
    return np.column_stack([np.minimum(model_ranges[:, 0], low),
                            np.maximum(model_ranges[:, 1], high)])  # fmt: skip


def check_kinematics(inputs: EpisodeInputs, tolerance_rad: float) -> Finding:
    """Poses and extrinsics finite, from joints inside the arm's bounds (+ tolerance): the
    wider of its model's ranges and the rig's configured limits. A joint past both (a wrapped
    encoder, a wrong zero) gives a pose that is not the arm's."""
    from raiden_platform.kinematics.model import ArmKinematics  # MuJoCo only when checking

    kinematics = inputs.metadata.get().get("kinematics")
    if not isinstance(kinematics, dict) or not kinematics:
        return Finding(False, None, tolerance_rad, "not checked: metadata.json has no "
                       "kinematics (converted before poses were written)",
                       severity="warning")  # fmt: skip
    bad: list[str] = []
    worst = 0.0
    pose_keys = [layout.ACTUAL_POSES_KEY, layout.ACTION_KEY]
    for arm, spec in kinematics.items():
        side, model = (spec.get("side"), spec.get("model")) if isinstance(spec, dict) else (0, 0)
        if not isinstance(side, str) or not isinstance(model, str):
            raise InputError(inputs.metadata.path, f"kinematics.{arm} lacks side or model")
        try:
            model_ranges = ArmKinematics.from_model(model).joint_ranges
        except ConfigError as exc:
            raise InputError(inputs.metadata.path, f"kinematics.{arm}: {exc}") from None
        configured = _nested_limits(inputs, arm)
        ranges = _bounds(model_ranges, configured)
        whose = f"{model}'s range" + (" and the rig's limits" if configured else "")
        pose_keys += [layout.POSE_PREFIX + side, layout.POSE_CMD_PREFIX + side]
        for key, joints in _arrays(inputs, [f"{arm}_joint_pos_7d", f"{arm}_joint_cmd"]).items():
            q = joints[:, :6]
            excess = np.maximum(ranges[:, 0] - q, q - ranges[:, 1])
            excess[~np.isfinite(excess)] = np.inf
            if excess.size and float(excess.max()) > tolerance_rad:
                row, joint = np.unravel_index(int(np.argmax(excess)), excess.shape)
                bad.append(f"{key} joint {joint + 1} = {q[row, joint]:.3f} rad at frame {row}, "
                           f"outside [{ranges[joint, 0]:.3f}, {ranges[joint, 1]:.3f}] "
                           f"({whose})")  # fmt: skip
            worst = max(worst, float(excess.max()) if excess.size else 0.0)
    arrays = _arrays(inputs, pose_keys)
    for camera in inputs.cameras:
        path = inputs.processed_dir / layout.EXTRINSICS_DIR / f"{camera}.npy"
        if path.is_file():
            arrays[f"{layout.EXTRINSICS_DIR}/{camera}.npy"] = np.asarray(load_npy(path).get())
    for key, array in arrays.items():
        if not np.all(np.isfinite(array)):
            bad.append(f"{key}: {int(np.sum(~np.isfinite(array)))} NaN/inf values")
    if bad:
        return Finding(False, worst, tolerance_rad, "; ".join(bad))
    return Finding(True, max(worst, 0.0), tolerance_rad,
                   f"poses of {', '.join(kinematics)} finite ({len(arrays)} arrays), joints "
                   f"inside their bounds within {tolerance_rad:g} rad")  # fmt: skip
