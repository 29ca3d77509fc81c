"""The data checks of a processed episode: frame counts, drops, sync, robot rate and coverage,
finite values, joint limits, depth, monotonic time. Each returns a `Finding` (no name, no
severity: `validation` adds those) or raises `InputError` when its input is unusable."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout
from raiden_platform.conversion.validation.inputs import EpisodeInputs, InputError, as_number

Severity = Literal["error", "warning"]
#: Per arm, (lower, upper) joint limits in rad, checked against lowdim's `<arm>_joint_pos`.
JointLimits = Mapping[str, tuple[Sequence[float], Sequence[float]]]
_NS_PER_MS = 1e6


@dataclass(frozen=True, slots=True)
class Finding:
    passed: bool
    measured_value: float | None
    threshold: float | None
    message: str
    severity: Severity | None = None  # set only where the outcome decides it (a check not run)


def _listing(values: Mapping[str, float], unit: str = "", digits: int = 0) -> str:
    return ", ".join(f"{name} {value:.{digits}f}{unit}" for name, value in values.items())


def _nested(value: Any, *keys: str) -> Any:
    """value[k0][k1]..., or None where a level is missing or not a mapping (optional data)."""
    for key in keys:
        if not isinstance(value, Mapping):
            return None
        value = value.get(key)
    return value


def check_frame_counts(inputs: EpisodeInputs) -> Finding:
    """Every camera's timestamps, RGB and depth PNGs, every lowdim row and the metadata's
    frame_count agree."""
    grid = inputs.lowdim_array(layout.GRID_KEY)
    counts = {f"{layout.LOWDIM_FILE} {layout.GRID_KEY}": len(grid)}
    for key, array in inputs.lowdim_arrays().items():
        if array.ndim >= 1 and len(array) != len(grid) and key not in layout.EPISODE_KEYS:
            counts[f"{layout.LOWDIM_FILE} {key}"] = len(array)
    if inputs.metadata.problem is None and "frame_count" in inputs.metadata.value:
        counts[f"{layout.METADATA_FILE} frame_count"] = int(
            as_number(inputs.metadata, "frame_count")
        )
    for camera in inputs.cameras:
        counts[f"{layout.TIMESTAMPS_DIR}/{camera}.npy"] = len(inputs.camera_timestamps(camera))
        counts[f"{layout.RGB_DIR}/{camera}"] = len(inputs.frame_files(layout.RGB_DIR, camera))
        if (inputs.processed_dir / layout.DEPTH_DIR / camera).is_dir():
            depth = inputs.frame_files(layout.DEPTH_DIR, camera)
            counts[f"{layout.DEPTH_DIR}/{camera}"] = len(depth)
    spread = max(counts.values()) - min(counts.values())
    if spread == 0:
        return Finding(True, 0.0, 0.0, f"{len(grid)} frames for every camera "
                       f"({', '.join(inputs.cameras)}) and every lowdim array")  # fmt: skip
    groups: dict[int, list[str]] = {}
    for source, count in counts.items():
        groups.setdefault(count, []).append(source)
    parts = [f"{count} in {', '.join(sources[:4])}" + (f" and {len(sources) - 4} more"
             if len(sources) > 4 else "") for count, sources in sorted(groups.items())]  # fmt: skip
    return Finding(False, float(spread), 0.0, f"frame counts differ by {spread}: "
                   + "; ".join(parts))  # fmt: skip


def check_dropped_frames(inputs: EpisodeInputs, max_per_camera: int) -> Finding:
    """Grid slots each camera missed, from metadata.json's sync stats."""
    missing = {camera: as_number(inputs.metadata, "sync", "cameras", camera, "missing")
               for camera in inputs.cameras}  # fmt: skip
    worst = max(missing, key=lambda camera: missing[camera])
    slots = _nested(inputs.metadata.value, "sync", "dropped_slots")
    dropped = f"; {slots} grid slots dropped" if isinstance(slots, int) else ""
    passed = missing[worst] <= max_per_camera
    verdict = "within" if passed else "over"
    return Finding(passed, missing[worst], float(max_per_camera),
                   f"{missing[worst]:.0f} missing frames in {worst}, {verdict} the limit of "
                   f"{max_per_camera} per camera ({_listing(missing)}){dropped}")  # fmt: skip


def _abs_sync_errors_ns(inputs: EpisodeInputs) -> dict[str, npt.NDArray[np.float64]]:
    """|frame time - grid time| per camera, over the slots the camera filled."""
    errors = {}
    arrays = inputs.lowdim_arrays()
    for camera in inputs.cameras:
        error = inputs.lowdim_array(layout.SYNC_ERROR_PREFIX + camera).astype(np.float64)
        source = arrays.get(layout.FRAME_INDEX_PREFIX + camera)
        if source is not None and source.shape == error.shape:
            error = error[source >= 0]  # -1: a flagged missing slot, its error is a placeholder
        errors[camera] = np.abs(error[np.isfinite(error)])  # NaN is finite_values' to report
    return errors


def check_sync_p99(inputs: EpisodeInputs, limit_ms: float) -> Finding:
    p99_ms = {camera: float(np.percentile(error, 99)) / _NS_PER_MS if len(error) else 0.0
              for camera, error in _abs_sync_errors_ns(inputs).items()}  # fmt: skip
    worst = max(p99_ms, key=lambda camera: p99_ms[camera])
    passed = p99_ms[worst] <= limit_ms
    return Finding(passed, p99_ms[worst], limit_ms,
                   f"sync error p99 {p99_ms[worst]:.2f} ms in {worst} "
                   f"({'within' if passed else 'over'} {limit_ms:.2f} ms; "
                   f"{_listing(p99_ms, ' ms', 2)}; from {layout.LOWDIM_FILE})")  # fmt: skip


def _period_ns(inputs: EpisodeInputs) -> tuple[float, str]:
    value = inputs.metadata.value.get("period_ns") if inputs.metadata.problem is None else None
    if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
        return float(value), f"{layout.METADATA_FILE} period_ns"
    steps = np.diff(inputs.grid_ns())
    if not np.any(steps > 0):
        raise InputError(inputs.metadata.path, "no period_ns, and no grid to estimate it from")
    return float(np.median(steps[steps > 0])), "the grid's median interval"


def check_sync_max(inputs: EpisodeInputs, period_fraction: float) -> Finding:
    """The largest |sync error|, from lowdim.npz and the metadata's per-camera max_error_ns."""
    max_ms = {camera: float(error.max()) / _NS_PER_MS if len(error) else 0.0
              for camera, error in _abs_sync_errors_ns(inputs).items()}  # fmt: skip
    metadata = inputs.metadata.value if inputs.metadata.problem is None else {}
    for camera in max_ms:
        value = _nested(metadata, "sync", "cameras", camera, "max_error_ns")
        if isinstance(value, int | float) and not isinstance(value, bool):
            max_ms[camera] = max(max_ms[camera], abs(float(value)) / _NS_PER_MS)
    period_ns, source = _period_ns(inputs)
    limit_ms = period_fraction * period_ns / _NS_PER_MS
    worst = max(max_ms, key=lambda camera: max_ms[camera])
    passed = max_ms[worst] <= limit_ms
    return Finding(passed, max_ms[worst], limit_ms,
                   f"max sync error {max_ms[worst]:.2f} ms in {worst} "
                   f"({'within' if passed else 'over'} {limit_ms:.2f} ms = {period_fraction:g} "
                   f"of the {period_ns / _NS_PER_MS:.2f} ms period from {source}; "
                   f"{_listing(max_ms, ' ms', 2)})")  # fmt: skip


def check_robot_rate(inputs: EpisodeInputs, min_hz: float) -> Finding:
    """The raw robot sample rate inside the camera window."""
    grid, times = inputs.grid_ns(), inputs.robot_timestamps()
    inside = np.sort(times[(times >= grid[0]) & (times <= grid[-1])])
    span_s = (int(inside[-1]) - int(inside[0])) / 1e9 if len(inside) >= 2 else 0.0
    rate_hz = (len(inside) - 1) / span_s if span_s > 0 else 0.0
    passed = rate_hz >= min_hz
    return Finding(passed, rate_hz, min_hz,
                   f"robot_data.npz: {rate_hz:.1f} Hz in the camera window ({len(inside)} "
                   f"samples over {span_s:.3f} s; minimum {min_hz:g} Hz)")  # fmt: skip


def check_joint_coverage(inputs: EpisodeInputs, min_fraction: float, max_gap_ns: int) -> Finding:
    """The fraction of the camera window [first grid time, last grid time] that lies between
    two robot samples at most `max_gap_ns` apart (where interpolated joints can be trusted)."""
    grid, times = inputs.grid_ns(), np.sort(inputs.robot_timestamps())
    start, end = int(grid[0]), int(grid[-1])
    if end <= start:
        raise InputError(inputs.lowdim.path, "the grid's last time is not after its first")
    low, high = times[:-1], times[1:]
    usable = (high - low) <= max_gap_ns
    overlap = np.minimum(high, end) - np.maximum(low, start)
    covered = int(np.sum(np.clip(overlap[usable], 0, None)))
    fraction = covered / (end - start)
    notes = []
    if len(times) and times[0] > start:
        notes.append(f"robot data starts {(times[0] - start) / _NS_PER_MS:.1f} ms after the "
                     "first frame")  # fmt: skip
    if len(times) and times[-1] < end:
        notes.append(f"ends {(end - times[-1]) / _NS_PER_MS:.1f} ms before the last frame")
    if (gaps := int(np.sum(~usable & (overlap > 0)))) > 0:
        plural = "s" if gaps != 1 else ""
        notes.append(f"{gaps} gap{plural} over {max_gap_ns / _NS_PER_MS:g} ms inside the window")
    detail = f" ({'; '.join(notes)})" if notes else ""
    passed = fraction >= min_fraction
    return Finding(passed, fraction, min_fraction,
                   f"robot_data.npz covers {fraction:.2%} of the {(end - start) / 1e9:.3f} s "
                   f"camera window (minimum {min_fraction:.2%}){detail}")  # fmt: skip


def check_finite(inputs: EpisodeInputs) -> Finding:
    """No NaN or inf in any float array of lowdim.npz."""
    bad: dict[str, tuple[int, int]] = {}  # key -> (count, first row)
    for key, array in inputs.lowdim_arrays().items():
        if array.dtype.kind in "fc" and array.ndim >= 1:
            finite = np.isfinite(array)
            if not finite.all():
                bad[key] = (int(np.sum(~finite)), int(np.argwhere(~finite)[0][0]))
    total = sum(count for count, _ in bad.values())
    if not total:
        return Finding(True, 0.0, 0.0, f"no NaN or inf in {layout.LOWDIM_FILE}")
    where = ", ".join(f"{count} in {key!r} (first at row {row})"
                      for key, (count, row) in bad.items())  # fmt: skip
    return Finding(False, float(total), 0.0, f"{layout.LOWDIM_FILE}: {total} NaN/inf values: "
                   f"{where}")  # fmt: skip


def joint_limits_from_metadata(inputs: EpisodeInputs) -> dict[str, tuple[list[float], list[float]]]:
    """metadata.json's {arm: {"lower": [...], "upper": [...]}}; empty when it has none."""
    if inputs.metadata.problem is not None or "joint_limits" not in inputs.metadata.value:
        return {}
    raw = inputs.metadata.value["joint_limits"]
    limits = {}
    try:
        for arm, bounds in raw.items():
            lower = [float(v) for v in bounds["lower"]]
            upper = [float(v) for v in bounds["upper"]]
            if len(lower) != len(upper):
                raise ValueError(f"{arm}: {len(lower)} lower and {len(upper)} upper limits")
            limits[str(arm)] = (lower, upper)
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(inputs.metadata.path, f"malformed joint_limits ({exc!r})") from exc
    return limits


def _arm_positions(inputs: EpisodeInputs, arm: str, joints: int) -> tuple[str, npt.NDArray[Any]]:
    arrays = inputs.lowdim_arrays()
    for key in (f"{arm}_joint_pos", f"{arm}_joint_pos_7d"):
        if key in arrays and arrays[key].ndim == 2 and arrays[key].shape[1] == joints:
            return key, inputs.lowdim_array(key)
    raise InputError(inputs.lowdim.path, f"no {arm}_joint_pos array with {joints} joints")


def check_joint_limits(inputs: EpisodeInputs, limits: JointLimits, tolerance_rad: float) -> Finding:
    """Measured joints stay within their limits, give or take `tolerance_rad`."""
    if not limits:
        return Finding(False, None, tolerance_rad, "not checked: no joint limits were passed "
                       f"and {layout.METADATA_FILE} has none", severity="warning")  # fmt: skip
    worst: tuple[float, str] = (-np.inf, "")
    for arm, (lower, upper) in limits.items():
        key, positions = _arm_positions(inputs, arm, len(lower))
        low, high = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        values = positions.astype(np.float64)
        excess = np.maximum(low - values, values - high)  # > 0: beyond a limit
        excess[~np.isfinite(excess)] = -np.inf  # NaN is finite_values' to report
        if excess.size and (largest := float(excess.max())) > worst[0]:
            row, joint = (int(i) for i in np.unravel_index(int(np.argmax(excess)), excess.shape))
            worst = (largest, f"{key} joint {joint} = {values[row, joint]:.3f} rad at frame "
                              f"{row}, limits [{low[joint]:.3f}, {high[joint]:.3f}]")  # fmt: skip
    measured = max(worst[0], 0.0)
    passed = measured <= tolerance_rad
    arms = ", ".join(limits)
    if measured == 0.0:
        return Finding(True, 0.0, tolerance_rad, f"every joint of {arms} within its limits")
    verdict = "within" if passed else "over"
    return Finding(passed, measured, tolerance_rad, f"{worst[1]}: {measured:.3f} rad beyond, "
                   f"{verdict} the {tolerance_rad:g} rad tolerance")  # fmt: skip


def check_depth_valid(inputs: EpisodeInputs, min_ratio: float, samples: int) -> Finding:
    """The fraction of nonzero (valid) depth pixels, on a few frames spread over each camera."""
    ratios: dict[str, float] = {}
    for camera in inputs.cameras:
        files = inputs.frame_files(layout.DEPTH_DIR, camera)
        if not files:
            continue
        picks = sorted({round(i) for i in np.linspace(0, len(files) - 1, samples)})
        fractions = []
        for path in (files[i] for i in picks):
            import cv2  # loaded only when validating: importing the library stays light

            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None or image.dtype != np.uint16 or image.size == 0:
                found = "unreadable" if image is None else f"{image.dtype} {image.shape}"
                raise InputError(path, f"not a uint16 depth PNG ({found})")
            fractions.append(np.count_nonzero(image) / image.size)
        ratios[camera] = float(np.mean(fractions))
    if not ratios:
        return Finding(True, None, min_ratio, "no depth images: nothing to check")
    worst = min(ratios, key=lambda camera: ratios[camera])
    passed = ratios[worst] >= min_ratio
    return Finding(passed, ratios[worst], min_ratio,
                   f"{ratios[worst]:.1%} valid depth pixels in {layout.DEPTH_DIR}/{worst} "
                   f"(minimum {min_ratio:.0%}; {_listing(ratios, '', 3)}; up to {samples} "
                   "frames sampled per camera)")  # fmt: skip


def check_monotonic(inputs: EpisodeInputs) -> Finding:
    """Grid and robot timestamps strictly increase; a camera's never go back (a frame used
    for two grid slots repeats its time: sync reports it as a duplicate). Flagged missing
    slots (-1) are left out."""
    series = {f"{layout.LOWDIM_FILE} {layout.GRID_KEY}": inputs.lowdim_array(layout.GRID_KEY)}
    repeats_allowed = set()
    for camera in inputs.cameras:
        name = f"{layout.TIMESTAMPS_DIR}/{camera}.npy"
        times = inputs.camera_timestamps(camera)
        series[name] = times[times >= 0] if times.ndim == 1 else times
        repeats_allowed.add(name)
    skipped = ""
    try:  # robot_rate_hz and joint_coverage already fail on unusable robot data
        series["robot_data.npz timestamps"] = inputs.robot_timestamps()
    except InputError as exc:
        skipped = f"; not checked: {exc}"
    bad = []
    total = 0
    for source, times in series.items():
        if times.ndim != 1:
            raise InputError(inputs.processed_dir / source.split(" ")[0],
                             f"timestamps have shape {times.shape}")  # fmt: skip
        steps = np.diff(times.astype(np.int64))
        wrong = steps < 0 if source in repeats_allowed else steps <= 0
        if count := int(np.sum(wrong)):
            total += count
            bad.append(f"{source}: {count} steps not increasing (first after index "
                       f"{int(np.argmax(wrong))})")  # fmt: skip
    if not total:
        return Finding(True, 0.0, 0.0, f"{len(series)} timestamp series increase" + skipped)
    return Finding(False, float(total), 0.0, "; ".join(bad) + skipped)
