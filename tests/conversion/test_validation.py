"""Validation of a converted episode: a clean one passes every check; breaking one thing fails
exactly the check that covers it, with a message naming the file or value."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from raiden_platform.conversion import layout
from raiden_platform.conversion.validation import (
    CHECK_NAMES,
    CheckResult,
    ValidationReport,
    ValidationThresholds,
    validate_episode,
)
from tests.conversion.processed_fixture import (
    ARMS,
    LOWER,
    UPPER,
    EpisodeData,
    EpisodePaths,
    episode_data,
    recommit_raw,
    robot_arrays,
    write_episode,
)
from tests.fixtures.realsense_bag import COLOR_TOPIC, OLD_BAG, miscounted_bag, unindexed_bag

DEFAULTS = ValidationThresholds()


def _validate(paths: EpisodePaths, thresholds: ValidationThresholds = DEFAULTS,
              **kwargs: object) -> ValidationReport:  # fmt: skip
    return validate_episode(paths.raw, paths.processed, thresholds, **kwargs)  # type: ignore[arg-type]


def _failed(report: ValidationReport) -> set[str]:
    return {check.name for check in report.checks if not check.passed}


def _broken(tmp_path: Path, breaks: Callable[[EpisodeData], None]) -> ValidationReport:
    data = episode_data()
    breaks(data)
    return _validate(write_episode(tmp_path, data))


def test_a_clean_episode_passes_every_check(tmp_path: Path) -> None:
    report = _validate(write_episode(tmp_path))
    assert [check.name for check in report.checks] == list(CHECK_NAMES)
    assert _failed(report) == set(), report.summary()
    assert report.passed and report.blocking == [] and report.warnings == []
    assert report.summary() == "validation passed: 17 checks, 0 blocking, 0 warnings"
    sync = report.result("sync_error_p99_ms")
    assert sync.measured_value == pytest.approx(1.0) and sync.threshold == 5.0
    assert report.result("sync_error_max_ms").threshold == pytest.approx(16.667, abs=1e-3)
    assert report.result("robot_rate_hz").measured_value == pytest.approx(100.0)
    assert report.result("joint_coverage").measured_value == 1.0
    assert report.result("depth_valid_ratio").severity == "warning"
    assert "cameras/left_wrist.svo2: 26 frames" in report.result("container_integrity").message


def test_unequal_frame_counts(tmp_path: Path) -> None:
    def one_frame_short(data: EpisodeData) -> None:
        data.camera_ns["left_wrist"] = data.camera_ns["left_wrist"][:-1]

    report = _broken(tmp_path, one_frame_short)
    assert _failed(report) == {"frame_counts_equal"}
    check = report.result("frame_counts_equal")
    assert check.measured_value == 1.0 and not report.passed
    assert "19 in timestamps/left_wrist.npy, rgb/left_wrist, depth/left_wrist" in check.message


def test_dropped_frames_over_the_limit(tmp_path: Path) -> None:
    def drops(data: EpisodeData) -> None:
        data.metadata["sync"]["cameras"]["left_wrist"]["missing"] = 5

    check = _broken(tmp_path, drops).result("dropped_frames")
    assert not check.passed and check.measured_value == 5 and check.threshold == 3
    assert "5 missing frames in left_wrist" in check.message


def test_sync_error_p99_over_the_threshold(tmp_path: Path) -> None:
    def late_frame(data: EpisodeData) -> None:
        data.lowdim[layout.SYNC_ERROR_PREFIX + "left_wrist"][5] = 12_000_000

    report = _broken(tmp_path, late_frame)
    assert _failed(report) == {"sync_error_p99_ms"}
    check = report.result("sync_error_p99_ms")
    assert check.measured_value is not None and check.measured_value > 5.0
    assert "left_wrist" in check.message and "lowdim.npz" in check.message


def test_sync_error_max_counts_the_metadata_stats(tmp_path: Path) -> None:
    def late_in_metadata(data: EpisodeData) -> None:
        data.metadata["sync"]["cameras"]["scene"]["max_error_ns"] = 20_000_000

    report = _broken(tmp_path, late_in_metadata)
    assert _failed(report) == {"sync_error_max_ms"}
    check = report.result("sync_error_max_ms")
    assert check.measured_value == pytest.approx(20.0)
    assert "max sync error 20.00 ms in scene" in check.message


def test_low_robot_rate(tmp_path: Path) -> None:
    def half_rate(data: EpisodeData) -> None:
        data.robot = robot_arrays(int(data.robot["timestamps"][0]),
                                  int(data.robot["timestamps"][-1]), 20_000_000)  # fmt: skip

    report = _broken(tmp_path, half_rate)
    assert _failed(report) == {"robot_rate_hz"}
    check = report.result("robot_rate_hz")
    assert check.measured_value == pytest.approx(50.0) and check.threshold == 95.0
    assert "robot_data.npz: 50.0 Hz" in check.message


@pytest.mark.parametrize("hole", ["end", "gap"])
def test_joint_coverage_of_the_camera_window(tmp_path: Path, hole: str) -> None:
    def uncovered(data: EpisodeData) -> None:
        times = data.robot["timestamps"]
        if hole == "end":  # robot data stops at frame 15
            keep = times <= data.grid_ns[15]
        else:  # 100 ms without samples in the middle
            keep = (times < data.grid_ns[5]) | (times > data.grid_ns[5] + 100_000_000)
        data.robot = {key: array[keep] for key, array in data.robot.items()}

    report = _broken(tmp_path, uncovered)
    # a gap also leaves fewer samples in the window: the rate falls with it
    assert _failed(report) == {"joint_coverage"} | ({"robot_rate_hz"} if hole == "gap" else set())
    check = report.result("joint_coverage")
    assert check.measured_value is not None and check.measured_value < 0.99
    expected = "ends 143.3 ms before the last frame" if hole == "end" else "1 gap over 50 ms"
    assert expected in check.message


def test_nan_in_joints(tmp_path: Path) -> None:
    def nan(data: EpisodeData) -> None:
        data.lowdim[layout.JOINTS_KEY][3, 2] = np.nan

    report = _broken(tmp_path, nan)
    assert _failed(report) == {"finite_values"}
    check = report.result("finite_values")
    assert check.measured_value == 1.0
    assert "1 in 'joints' (first at row 3)" in check.message


def test_a_joint_beyond_its_limit(tmp_path: Path) -> None:
    def beyond(data: EpisodeData) -> None:
        data.lowdim["follower_left_joint_pos"][4, 1] = UPPER[1] + 0.2

    report = _broken(tmp_path, beyond)
    assert _failed(report) == {"joint_limits"}
    check = report.result("joint_limits")
    assert check.measured_value == pytest.approx(0.2) and check.threshold == 0.05
    assert "follower_left_joint_pos joint 1 = 3.800 rad at frame 4" in check.message


def test_joint_limits_passed_in_replace_the_metadata_ones(tmp_path: Path) -> None:
    paths = write_episode(tmp_path)
    tight = {arm: ([0.0] * 6, [0.4] * 6) for arm in ARMS}
    check = _validate(paths, joint_limits=tight).result("joint_limits")
    assert not check.passed and check.severity == "error"
    loose = {arm: (LOWER, UPPER) for arm in ARMS}
    assert _validate(paths, joint_limits=loose).result("joint_limits").passed


def test_without_joint_limits_the_check_is_a_warning(tmp_path: Path) -> None:
    def no_limits(data: EpisodeData) -> None:
        del data.metadata["joint_limits"]

    report = _broken(tmp_path, no_limits)
    check = report.result("joint_limits")
    assert not check.passed and check.severity == "warning" and report.passed
    assert "no joint limits" in check.message


def test_non_monotonic_timestamps(tmp_path: Path) -> None:
    def swapped(data: EpisodeData) -> None:
        data.camera_ns["scene"][[6, 7]] = data.camera_ns["scene"][[7, 6]]

    report = _broken(tmp_path, swapped)
    assert _failed(report) == {"timestamps_monotonic"}
    check = report.result("timestamps_monotonic")
    assert "timestamps/scene.npy: 1 steps not increasing (first after index 6)" in check.message


def test_low_depth_validity_is_a_warning(tmp_path: Path) -> None:
    def sparse(data: EpisodeData) -> None:
        data.depth_valid_fraction = 0.2

    report = _broken(tmp_path, sparse)
    assert _failed(report) == {"depth_valid_ratio"}
    check = report.result("depth_valid_ratio")
    assert check.severity == "warning" and report.passed and report.warnings == [check]
    assert check.measured_value is not None and check.measured_value < 0.5
    assert "depth/" in check.message


def test_a_flipped_byte_in_an_rgb_png(tmp_path: Path) -> None:
    paths = write_episode(tmp_path)
    png = paths.processed / "rgb" / "scene" / layout.frame_file(3)
    content = bytearray(png.read_bytes())
    content[-20] ^= 0xFF
    png.write_bytes(bytes(content))
    report = _validate(paths)
    assert _failed(report) == {"processed_manifest"}
    check = report.result("processed_manifest")
    assert "rgb/scene/000003.png: sha256 differs" in check.message and check.measured_value == 1


def test_raw_files_missing_or_extra(tmp_path: Path) -> None:
    paths = write_episode(tmp_path)
    (paths.raw / "robot_data.npz").rename(paths.raw / "robot_data.old")
    report = _validate(paths)
    check = report.result("raw_manifest")
    assert not check.passed and check.measured_value == 2
    assert "robot_data.npz: missing" in check.message
    assert "robot_data.old: not in the manifest" in check.message
    assert "not checked" in report.result("robot_rate_hz").message  # robot_data.npz is gone


@pytest.mark.parametrize(
    ("listed", "reason"),
    [("../escape.bin", "'..'"), ("cameras\\scene.db3", "backslash"), ("a//b.bin", "empty"),
     ("/etc/passwd", "absolute")],
)  # fmt: skip
def test_a_manifest_path_outside_the_episode(tmp_path: Path, listed: str, reason: str) -> None:
    """The storage layer's rule (raiden_platform.manifest_paths), not a looser one of its own."""
    paths = write_episode(tmp_path)
    manifest = json.loads((paths.raw / "manifest.json").read_text())
    manifest["files"].append({"path": listed, "bytes": 1, "sha256": "0" * 64})
    (paths.raw / "manifest.json").write_text(json.dumps(manifest))
    check = _validate(paths).result("raw_manifest")
    assert not check.passed
    assert f"{listed!r}: not a path inside the episode" in check.message and reason in check.message


def test_output_from_another_raw_episode(tmp_path: Path) -> None:
    def other_source(data: EpisodeData) -> None:
        data.metadata["source_manifest_sha256"] = "0" * 64

    report = _broken(tmp_path, other_source)
    assert _failed(report) == {"source_manifest"}
    assert "source_manifest_sha256 000000000000" in report.result("source_manifest").message


@pytest.mark.parametrize(("camera", "suffix", "expected"), [
    ("left_wrist", ".svo2", "is cut short"),
    ("scene", ".db3", "database disk image is malformed"),
])  # fmt: skip
def test_a_truncated_container(tmp_path: Path, camera: str, suffix: str, expected: str) -> None:
    paths = write_episode(tmp_path)
    container = paths.raw / "cameras" / f"{camera}{suffix}"
    content = container.read_bytes()
    container.write_bytes(content[: len(content) // 2])
    recommit_raw(paths)  # cut before the commit, as a crash would leave it
    report = _validate(paths)
    assert _failed(report) == {"container_integrity"}
    check = report.result("container_integrity")
    assert f"cameras/{camera}{suffix}" in check.message and expected in check.message
    assert check.measured_value == 1.0


def _emptied(bag: Path) -> None:
    bag.write_bytes(b"")


def _cut_in_half(bag: Path) -> None:
    bag.write_bytes(OLD_BAG.read_bytes()[: OLD_BAG.stat().st_size // 2])


def _unindexed(bag: Path) -> None:
    unindexed_bag(bag)


def _miscounted(bag: Path) -> None:
    miscounted_bag(bag)


@pytest.mark.parametrize(("damage", "expected"), [
    (_emptied, "cameras/left_wrist.bag: empty file"),
    (_cut_in_half, "left_wrist.bag: not a readable ROS1 bag: the index is said to start"),
    (_unindexed, "left_wrist.bag: not a readable ROS1 bag: unindexed"),
    (_miscounted, "cameras/left_wrist.bag: chunk 1 of 6 (byte 4117): messages in its index"
                  f" data records differ from the bag's index: {COLOR_TOPIC} 2, not 3"),
])  # fmt: skip
def test_a_bag_is_checked_by_its_index(
    tmp_path: Path, damage: Callable[[Path], None], expected: str
) -> None:
    data = episode_data()
    data.containers = {"scene": ".db3", "left_wrist": ".bag"}
    paths = write_episode(tmp_path, data)
    check = _validate(paths).result("container_integrity")
    assert check.passed and "cameras/left_wrist.bag: 12 color, 12 depth" in check.message
    damage(paths.raw / "cameras" / "left_wrist.bag")
    recommit_raw(paths)
    report = _validate(paths)
    assert _failed(report) == {"container_integrity"}
    check = report.result("container_integrity")
    assert expected in check.message and check.measured_value == 1.0


def test_missing_lowdim_fails_the_checks_that_need_it(tmp_path: Path) -> None:
    paths = write_episode(tmp_path)
    (paths.processed / layout.LOWDIM_FILE).unlink()
    report = _validate(paths)
    needs_lowdim = {"frame_counts_equal", "sync_error_p99_ms", "sync_error_max_ms",
                    "robot_rate_hz", "joint_coverage", "finite_values", "joint_limits",
                    "timestamps_monotonic", "fk_valid"}  # fmt: skip
    assert _failed(report) == needs_lowdim | {"processed_manifest"}
    for name in needs_lowdim:
        check = report.result(name)
        assert check.severity == "error" and check.measured_value is None
        assert check.message.startswith("not checked: ") and "lowdim.npz: missing" in check.message
    assert "lowdim.npz: missing" in report.result("processed_manifest").message


def test_corrupt_and_absent_inputs_never_raise(tmp_path: Path) -> None:
    paths = write_episode(tmp_path)
    (paths.processed / layout.LOWDIM_FILE).write_bytes(b"PK\x03\x04 not a zip")
    (paths.processed / layout.METADATA_FILE).write_text("{ truncated")
    report = _validate(paths)
    assert not report.passed
    assert "unreadable npz" in report.result("finite_values").message
    assert "metadata.json: unreadable JSON" in report.result("dropped_frames").message
    nothing = _validate(EpisodePaths(tmp_path / "absent", tmp_path / "absent-too"))
    assert _failed(nothing) == set(CHECK_NAMES)
    assert all(check.severity == "error" for check in nothing.blocking)


def test_severity_overrides_change_what_blocks(tmp_path: Path) -> None:
    def sparse_and_late(data: EpisodeData) -> None:
        data.depth_valid_fraction = 0.2
        data.lowdim[layout.SYNC_ERROR_PREFIX + "left_wrist"][5] = 12_000_000

    report = _broken(tmp_path, sparse_and_late)
    assert [c.name for c in report.blocking] == ["sync_error_p99_ms"] and not report.passed
    strict = ValidationThresholds(severity={"sync_error_p99_ms": "warning",
                                            "depth_valid_ratio": "error"})  # fmt: skip
    paths = EpisodePaths(tmp_path / "raw" / "pick_cube" / "0000",
                         tmp_path / "processed" / "pick_cube" / "0000")  # fmt: skip
    overridden = _validate(paths, strict)
    assert [c.name for c in overridden.blocking] == ["depth_valid_ratio"]
    assert [c.name for c in overridden.warnings] == ["sync_error_p99_ms"]
    assert overridden.summary() == (
        "validation failed: 17 checks, 1 blocking "
        "(depth_valid_ratio), 1 warning (sync_error_p99_ms)"
    )
    relaxed = ValidationThresholds(sync_error_p99_ms=15.0)
    assert _validate(paths, relaxed).passed


def test_thresholds_reject_unknown_checks_and_fields() -> None:
    with pytest.raises(ValidationError, match="unknown checks"):
        ValidationThresholds(severity={"sync_eror": "warning"})
    with pytest.raises(ValidationError):
        ValidationThresholds(severity={"dropped_frames": "fatal"})
    with pytest.raises(ValidationError, match="extra"):
        ValidationThresholds.model_validate({"max_drops": 3})
    toml_section = {"sync_error_p99_ms": 4.0, "severity": {"depth_valid_ratio": "error"}}
    assert ValidationThresholds.model_validate(toml_section).sync_error_p99_ms == 4.0


def test_reports_round_trip_through_json(tmp_path: Path) -> None:
    def late_frame(data: EpisodeData) -> None:
        data.lowdim[layout.SYNC_ERROR_PREFIX + "left_wrist"][5] = 12_000_000
        del data.metadata["joint_limits"]

    report = _broken(tmp_path, late_frame)
    text = json.dumps(report.to_json(), allow_nan=False)
    again = ValidationReport.from_json(json.loads(text))
    assert again == report and again.passed == report.passed
    row = report.result("sync_error_p99_ms").to_json()
    assert set(row) == {"name", "passed", "severity", "measured_value", "threshold", "message"}
    assert CheckResult.from_json(row) == report.result("sync_error_p99_ms")
    with pytest.raises(ValueError, match="unknown severity"):
        CheckResult.from_json({**row, "severity": "fatal"})


def test_a_flagged_missing_slot_is_not_a_sync_error(tmp_path: Path) -> None:
    def flagged(data: EpisodeData) -> None:  # MissingPolicy.FLAG: index -1, error meaningless
        data.lowdim[layout.FRAME_INDEX_PREFIX + "left_wrist"][5] = -1
        data.lowdim[layout.SYNC_ERROR_PREFIX + "left_wrist"][5] = 40_000_000

    report = _broken(tmp_path, flagged)
    assert report.result("sync_error_p99_ms").passed and report.result("sync_error_max_ms").passed


def test_metadata_without_sync_stats_names_the_key(tmp_path: Path) -> None:
    def no_sync(data: EpisodeData) -> None:
        del data.metadata["sync"]

    check = _broken(tmp_path, no_sync).result("dropped_frames")
    assert not check.passed and check.severity == "error"
    assert check.message.endswith("metadata.json: no 'sync'")
