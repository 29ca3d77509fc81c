"""Conversion end to end on episodes from the simulated rig (three cameras with their own
clocks: offsets, +-50 ppm drift, jitter, dropped frames; one mounted upside down)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from raiden_platform.clocks import fit_clock
from raiden_platform.conversion import layout
from raiden_platform.conversion.inputs import load_raw_episode, load_robot_data
from raiden_platform.conversion.pipeline import (
    ConversionOptions,
    convert_episode,
    extract_in_subprocess,
    prepare,
)
from raiden_platform.conversion.readers.realsense_reader import read_realsense_frames
from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
from raiden_platform.devices.timecode import read_timecode
from raiden_platform.episode import Manifest, RawMetadata
from raiden_platform.kinematics.model import ArmKinematics
from raiden_platform.kinematics.poses import ROT_Z_180
from raiden_platform.recording.episode_writer import build_manifest
from raiden_platform.recording.stalled_takes import common_window_ns
from tests.fixtures.calibration_files import HAND_EYE, LEFT_FROM_RIGHT, SCENE, calibrate_raw
from tests.fixtures.episodes import RecordedEpisodes, record_episodes

DRIFTS_PPM = (50.0, -50.0, 30.0)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    root = tmp_path_factory.mktemp("pipeline")
    return record_episodes(
        root,
        episodes=1,
        duration_s=2.5,
        timestamp_jitter_us=300.0,
        drop_rate=0.04,
        drifts_ppm=DRIFTS_PPM,
        upside_down=("right_wrist",),
    )


@pytest.fixture(scope="module")
def converted(
    recorded: RecordedEpisodes, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path]:
    data = tmp_path_factory.mktemp("converted")
    raw = recorded.copy_to(data)[0]
    out = data / "processed" / raw.parent.name / raw.name
    result = convert_episode(raw, out)
    assert not result.skipped and result.frames > 30
    return raw, out


def _load_png(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image


def test_output_layout_is_complete_and_consistent(converted: tuple[Path, Path]) -> None:
    raw, out = converted
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    frames = metadata["frame_count"]
    with np.load(out / layout.LOWDIM_FILE, allow_pickle=False) as lowdim:
        assert lowdim[layout.GRID_KEY].shape == (frames,)
        assert lowdim[layout.JOINTS_KEY].shape == (frames, 14)
        assert lowdim[layout.JOINTS_CMD_KEY].shape == (frames, 14)
        assert np.all(np.diff(lowdim[layout.GRID_KEY]) > 0)
    for camera in metadata["cameras"]:
        assert len(list((out / layout.RGB_DIR / camera).iterdir())) == frames
        assert len(list((out / layout.DEPTH_DIR / camera).iterdir())) == frames
        assert np.load(out / layout.TIMESTAMPS_DIR / f"{camera}.npy").shape == (frames,)
    depth = _load_png(out / layout.DEPTH_DIR / "scene" / layout.frame_file(0))
    assert depth.dtype == np.uint16 and depth.ndim == 2 and depth.max() > 0
    manifest = Manifest.model_validate_json((out / layout.MANIFEST_FILE).read_text())
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {e.path for e in manifest.files} == on_disk - {layout.MANIFEST_FILE}
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no staging left
    raw_manifest_sha = (
        __import__("hashlib").sha256((raw / "manifest.json").read_bytes()).hexdigest()
    )
    assert metadata["source_manifest_sha256"] == raw_manifest_sha


def test_upside_down_camera_is_rotated_by_its_flag(converted: tuple[Path, Path]) -> None:
    _, out = converted
    cameras = {c["name"]: c for c in json.loads((out / layout.CAMERAS_FILE).read_text())["cameras"]}
    assert cameras["right_wrist"]["rotation_deg"] == 180 and cameras["scene"]["rotation_deg"] == 0
    k = cameras["right_wrist"]["K"]
    assert k[0][2] == pytest.approx(
        cameras["right_wrist"]["width"] - 1 - cameras["scene"]["K"][0][2]
    )
    # The timecode sits in the top-left corner of the sensor image: after the turn it is
    # readable only once turned back.
    image = _load_png(out / layout.RGB_DIR / "right_wrist" / layout.frame_file(0))[..., ::-1]
    assert read_timecode(np.ascontiguousarray(image)) is None
    assert read_timecode(np.ascontiguousarray(image[::-1, ::-1])) is not None


def _true_capture_ns(out: Path, camera: str, frame: int, upside_down: bool) -> int:
    image = _load_png(out / layout.RGB_DIR / camera / layout.frame_file(frame))[..., ::-1]
    if upside_down:
        image = image[::-1, ::-1]
    value = read_timecode(np.ascontiguousarray(image))
    assert value is not None
    return value


def test_timestamps_are_the_true_capture_times(converted: tuple[Path, Path]) -> None:
    raw, out = converted
    raw_meta = json.loads((raw / "metadata.json").read_text())
    reference = fit_clock([tuple(s) for s in raw_meta["clock_offset_samples"]["scene"]])
    for camera in ("scene", "left_wrist", "right_wrist"):
        stamps = np.load(out / layout.TIMESTAMPS_DIR / f"{camera}.npy")
        host = reference.to_host(stamps)
        errors = [
            abs(int(host[i]) - _true_capture_ns(out, camera, i, camera == "right_wrist"))
            for i in range(0, len(stamps), 7)
        ]
        assert max(errors) < 2_000_000, (camera, max(errors))  # jitter 0.3 ms, fit residual


def test_camera_to_camera_sync_error(converted: tuple[Path, Path]) -> None:
    _, out = converted
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    half_period = metadata["period_ns"] / 2
    with np.load(out / layout.LOWDIM_FILE) as lowdim:
        for camera in ("left_wrist", "right_wrist"):
            error = np.abs(lowdim[layout.SYNC_ERROR_PREFIX + camera])
            assert error.max() <= half_period
            assert np.percentile(error, 99) <= 5_000_000


def test_the_retake_check_finds_the_converters_window(converted: tuple[Path, Path]) -> None:
    """`raiden demo`'s retake check (recording/stalled_takes.py) reads only what the take
    committed; its window where cameras and joints all have data is the sync's."""
    raw, out = converted
    metadata = RawMetadata.model_validate_json((raw / "metadata.json").read_text())
    with np.load(raw / "robot_data.npz") as robot:
        window = common_window_ns(metadata, robot["timestamps"])
    synced = json.loads((out / layout.METADATA_FILE).read_text())["sync"]["window_ns"]
    assert window is not None
    assert window == pytest.approx(tuple(synced), abs=10_000)  # 10 us


def test_every_injected_drop_is_reported(converted: tuple[Path, Path]) -> None:
    raw, out = converted
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    period = metadata["period_ns"]
    for camera in ("scene", "left_wrist", "right_wrist"):
        flipped = camera == "right_wrist"
        first = _true_capture_ns(out, camera, 0, flipped)
        last = _true_capture_ns(out, camera, metadata["frame_count"] - 1, flipped)
        # Ground truth: shutters fire on a shared grid, and the raw file holds what survived.
        recorded = [
            read_timecode(f.data)
            for f in read_realsense_frames(raw / "cameras" / f"{camera}.db3")
            if f.stream == "color"
        ]
        present = sum(1 for t in recorded if t is not None and first <= t <= last)
        injected = round((last - first) / period) + 1 - present
        assert metadata["source_gaps"][camera] == injected, camera
    assert sum(metadata["source_gaps"].values()) > 0  # 4 % drops over ~225 frames
    # A slot some camera misses is dropped from every camera, and counted.
    missing = sum(c["missing"] for c in metadata["sync"]["cameras"].values())
    assert metadata["sync"]["dropped_slots"] >= 1 and missing >= metadata["sync"]["dropped_slots"]


def test_joints_are_the_robot_data_on_the_grid(converted: tuple[Path, Path]) -> None:
    raw, out = converted
    with np.load(raw / "robot_data.npz") as robot, np.load(out / layout.LOWDIM_FILE) as lowdim:
        grid = lowdim[layout.GRID_KEY]
        times = robot["timestamps"]
        assert times[0] <= grid[0] and grid[-1] <= times[-1]  # never extrapolated
        names = sorted(
            {k.removesuffix("_joint_pos_7d") for k in robot.files if k.endswith("_7d")},
            key=lambda n: n.endswith("_r"),  # the seed's names: follower_l, follower_r
        )
        for block, name in enumerate(names):
            truth = robot[f"{name}_joint_pos_7d"].astype(np.float64)
            for column in range(7):
                expected = np.interp(grid - times[0], times - times[0], truth[:, column])
                got = lowdim[layout.JOINTS_KEY][:, block * 7 + column]
                assert np.max(np.abs(got - expected)) < 1e-6


def test_a_rerun_is_a_no_op_and_a_parameter_change_reconverts(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    out = tmp_path / "processed" / raw.parent.name / raw.name
    first = convert_episode(raw, out)
    inode = (out / layout.LOWDIM_FILE).stat().st_ino
    again = convert_episode(raw, out)
    assert again.skipped and again.conversion_key == first.conversion_key
    assert (out / layout.LOWDIM_FILE).stat().st_ino == inode
    changed = convert_episode(raw, out, ConversionOptions(png_compression=3))
    assert not changed.skipped and changed.conversion_key != first.conversion_key
    assert (
        json.loads((out / "metadata.json").read_text())["conversion_key"] == changed.conversion_key
    )
    forced = convert_episode(raw, out, ConversionOptions(png_compression=3), force=True)
    assert not forced.skipped
    assert sorted(p.name for p in out.parent.iterdir()) == [raw.name]


def test_extraction_in_a_child_process_gives_the_same_frames(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    job = prepare(raw, tmp_path / "out")
    try:
        here = job.extract("left_wrist")
        child = extract_in_subprocess(job, "left_wrist")  # same scratch dir: overwrites
        assert child.frames == here.frames and child.file_index() == here.file_index()
        assert np.array_equal(child.source_timestamps(), here.source_timestamps())
    finally:
        job.abandon()
    assert not job.staging.exists()


def _motion(times_ns: np.ndarray, origin_ns: int, column: int) -> np.ndarray:
    """A known smooth motion: human-like, up to 1 Hz and 1 rad."""
    t = (times_ns - origin_ns).astype(np.float64) / 1e9
    return 0.6 * np.sin(2 * np.pi * 0.7 * t + column) + 0.4 * np.sin(2 * np.pi * 1.0 * t)


#: The largest |second derivative| of `_motion`, rad/s^2.
_MOTION_ACCEL_MAX = 0.6 * (2 * np.pi * 0.7) ** 2 + 0.4 * (2 * np.pi * 1.0) ** 2


def _allowed_error(grid_ns: np.ndarray, times_ns: np.ndarray) -> np.ndarray:
    """1 mrad, or where the recorder paused (a stalled machine leaves a 20-40 ms gap)
    linear interpolation's own bound over the gap around the grid point: h^2/8 * max|f''|."""
    after = np.clip(np.searchsorted(times_ns, grid_ns), 1, len(times_ns) - 1)
    gap_s = (times_ns[after] - times_ns[after - 1]) / 1e9
    return np.maximum(1e-3, 1.05 * _MOTION_ACCEL_MAX * gap_s**2 / 8)


def test_interpolated_joints_are_within_a_milliradian_of_ground_truth(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    """The follower joints are replaced by a known function of time, sampled at the
    recorder's real (jittery) timestamps; the output must match that function on the grid:
    within 1 mrad, or interpolation's own bound where the recorder paused."""
    import hashlib

    raw = recorded.copy_to(tmp_path)[0]
    with np.load(raw / "robot_data.npz") as robot:
        data = {k: robot[k] for k in robot.files}
    times = data["timestamps"]
    origin = int(times[0])
    for key in (k for k in data if k.endswith("_joint_pos_7d")):
        data[key] = np.stack([_motion(times, origin, c) for c in range(7)], axis=1)
    np.savez(raw / "robot_data.npz", **data)
    manifest = json.loads((raw / "manifest.json").read_text())
    for entry in manifest["files"]:
        if entry["path"] == "robot_data.npz":
            content = (raw / "robot_data.npz").read_bytes()
            entry["bytes"], entry["sha256"] = len(content), hashlib.sha256(content).hexdigest()
    (raw / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "processed" / "0000"
    convert_episode(raw, out)
    with np.load(out / layout.LOWDIM_FILE) as lowdim:
        grid, joints = lowdim[layout.GRID_KEY], lowdim[layout.JOINTS_KEY]
    allowed = _allowed_error(grid, times)
    assert np.median(allowed) == 1e-3  # the recorder kept its 100 Hz nearly everywhere
    for block in range(2):
        for column in range(7):
            truth = _motion(grid, origin, column)
            error = np.abs(joints[:, block * 7 + column] - truth)
            assert (error < allowed).all(), (block, column, error.max())


def _stored_pngs(recording: Path, topic: str) -> set[str]:
    import hashlib
    import sqlite3

    with sqlite3.connect(recording) as db:
        payloads = [row[0] for row in db.execute(
            "SELECT m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
            " WHERE t.name LIKE ?", (f"%{topic}",))]  # fmt: skip
    db.close()
    return {hashlib.sha256(p[p.find(b"\x89PNG") :]).hexdigest() for p in payloads}


def test_stored_pngs_are_written_as_they_are_unless_turned(
    converted: tuple[Path, Path], tmp_path: Path
) -> None:
    """The sim cameras' depth is registered to colour in 1 mm units, so both stored PNGs are
    the output; the upside-down camera's must be decoded, turned and encoded."""
    raw, out = converted
    manifest = Manifest.model_validate_json((out / layout.MANIFEST_FILE).read_text())
    written = {e.path: e.sha256 for e in manifest.files}
    topics = {"rgb": "Color_0/image/data/compressed", "depth": "Depth_0/image/data/compressedDepth"}
    for kind, topic in topics.items():
        for camera, kept in (("scene", True), ("right_wrist", False)):  # right_wrist is turned
            stored = _stored_pngs(raw / "cameras" / f"{camera}.db3", topic)
            ours = {sha for path, sha in written.items() if path.startswith(f"{kind}/{camera}/")}
            assert ours and (ours <= stored) is kept and (not ours & stored) is not kept
    # Re-encoding instead gives other bytes, the same pixels, and another content address.
    again = tmp_path / "processed" / raw.parent.name / raw.name
    result = convert_episode(raw, again, ConversionOptions(keep_source_png=False))
    assert (
        result.conversion_key
        != json.loads((out / layout.METADATA_FILE).read_text())["conversion_key"]
    )
    for frame in (0, 7):
        for kind in (layout.RGB_DIR, layout.DEPTH_DIR):
            name = layout.frame_file(frame)
            kept_png = out / kind / "scene" / name
            encoded = again / kind / "scene" / name
            assert kept_png.read_bytes() != encoded.read_bytes()
            np.testing.assert_array_equal(_load_png(kept_png), _load_png(encoded))


def _lowdim(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / layout.LOWDIM_FILE, allow_pickle=False) as lowdim:
        return {key: lowdim[key] for key in lowdim.files}


def test_poses_are_the_fk_of_the_joints_in_upstreams_layout(converted: tuple[Path, Path]) -> None:
    _, out = converted
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    lowdim = _lowdim(out)
    arm = ArmKinematics.from_model("yam_4310_linear")
    arms = sorted(metadata["kinematics"].items(), key=lambda item: item[1]["side"] != "left")
    assert [spec["side"] for _, spec in arms] == ["left", "right"]
    for block, (_name, spec) in enumerate(arms):
        assert spec == {"side": spec["side"], "model": "yam_4310_linear", "site": "grasp_site"}
        for key, joints_key, layout_key in (
            (layout.POSE_PREFIX, layout.JOINTS_KEY, layout.ACTUAL_POSES_KEY),
            (layout.POSE_CMD_PREFIX, layout.JOINTS_CMD_KEY, layout.ACTION_KEY),
        ):
            joints = lowdim[joints_key][:, block * 7 : block * 7 + 7]
            poses = lowdim[key + spec["side"]]
            assert np.allclose(poses, arm.grasp_poses(joints[:, :6]), atol=1e-12)
            vector = lowdim[layout_key][:, block * 13 : block * 13 + 13]  # [pos3, rot9, grip]
            assert lowdim[layout_key].shape == (len(joints), 26)
            assert np.array_equal(vector[:, :3], poses[:, :3, 3])
            assert np.array_equal(vector[:, 3:12], poses[:, :3, :3].reshape(-1, 9))
            assert np.array_equal(vector[:, 12], joints[:, 6])


def test_without_a_calibration_every_camera_says_so(converted: tuple[Path, Path]) -> None:
    _, out = converted
    cameras = json.loads((out / layout.CAMERAS_FILE).read_text())
    assert cameras["calibration"]["calibrated"] is False
    for entry in cameras["cameras"]:
        assert entry["extrinsics"] == {
            "calibrated": False,
            "reason": "the episode has no calibration snapshot",
        }
    assert layout.T_LEFT_FROM_RIGHT_KEY not in _lowdim(out)
    assert not (out / layout.EXTRINSICS_DIR).exists()
    metadata = json.loads((out / layout.METADATA_FILE).read_text())
    assert metadata["calibration"]["calibrated"] is False
    assert metadata["converter_version"] == "1.3"


def _project(K: np.ndarray, camera_from_base: np.ndarray, point: np.ndarray) -> np.ndarray:
    p = camera_from_base @ np.append(point, 1.0)
    return (K @ (p[:3] / p[2]))[:2]


def test_a_calibrated_episode_gets_extrinsics_that_agree_with_the_turned_image(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    calibrate_raw(raw)
    out = tmp_path / "processed" / raw.parent.name / raw.name
    convert_episode(raw, out)
    lowdim, metadata = _lowdim(out), json.loads((out / layout.METADATA_FILE).read_text())
    assert np.allclose(lowdim[layout.T_LEFT_FROM_RIGHT_KEY], LEFT_FROM_RIGHT)
    assert metadata["calibration"]["calibrated"] and 2.9 < metadata["calibration"]["age_days"] < 3.1
    cameras = {c["name"]: c for c in json.loads((out / layout.CAMERAS_FILE).read_text())["cameras"]}
    assert cameras["scene"]["extrinsics"]["T_base_from_camera"] == SCENE.tolist()
    arm = ArmKinematics.from_model()
    followers = {s["side"]: n for n, s in metadata["kinematics"].items()}
    robot = load_robot_data(load_raw_episode(raw))  # keyed by arm name
    robot_times = robot["timestamps"]
    measured = {side: robot[f"{name}_joint_pos_7d"] for side, name in followers.items()}
    for camera, side in (("left_wrist", "left"), ("right_wrist", "right")):
        entry = cameras[camera]
        assert entry["extrinsics"]["calibrated"] and entry["extrinsics"]["per_frame"]
        extrinsics = np.load(out / entry["extrinsics"]["file"])
        frame_ns = np.load(out / layout.TIMESTAMPS_DIR / f"{camera}.npy")
        assert extrinsics.shape == (metadata["frame_count"], 4, 4)
        turned = entry["rotation_deg"] == 180
        assert turned == (camera == "right_wrist")
        for i in (0, len(frame_ns) // 2, len(frame_ns) - 1):
            # The joints where the frame was taken, not at the grid time.
            q = [np.interp(frame_ns[i] - robot_times[0], robot_times - robot_times[0],
                           measured[side][:, j].astype(float)) for j in range(6)]  # fmt: skip
            base = (LEFT_FROM_RIGHT if side == "right" else np.eye(4)) @ arm.grasp_poses(
                np.array([q]))[0]  # fmt: skip
            raw_pose = base @ HAND_EYE
            assert np.allclose(extrinsics[i], raw_pose @ (ROT_Z_180 if turned else np.eye(4)),
                               atol=1e-9)  # fmt: skip
            # A point 0.4 m in front of the lens lands, in the turned image with the turned
            # intrinsics, exactly where the raw image's pixel turns to.
            point = (raw_pose @ [0.03, -0.02, 0.4, 1.0])[:3]
            K = np.array(entry["K"])
            width, height = entry["width"], entry["height"]
            K_raw = K.copy()
            if turned:
                K_raw[0, 2], K_raw[1, 2] = width - 1 - K[0, 2], height - 1 - K[1, 2]
            u_raw = _project(K_raw, np.linalg.inv(raw_pose), point)
            u = _project(K, np.linalg.inv(extrinsics[i]), point)
            expected = np.array([width - 1, height - 1]) - u_raw if turned else u_raw
            assert np.allclose(u, expected, atol=1e-6)


def test_a_broken_calibration_snapshot_converts_uncalibrated_and_warns(
    recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    raw = recorded.copy_to(tmp_path)[0]
    calibrate_raw(raw)
    metadata = json.loads((raw / "metadata.json").read_text())
    metadata["calibration"]["cameras"]["scene"]["extrinsics"]["translation_vector"][0] = None
    (raw / "metadata.json").write_text(json.dumps(metadata))
    (raw / layout.MANIFEST_FILE).write_text(
        build_manifest(raw, metadata["episode_id"], complete=True).model_dump_json()
    )
    out = tmp_path / "processed" / raw.parent.name / raw.name
    convert_episode(raw, out)
    problem = json.loads((out / layout.METADATA_FILE).read_text())["calibration"]["problem"]
    field = "cameras.scene.extrinsics.translation_vector"
    assert problem == (f"calibration file {raw / 'calibration_results.json'}: {field}: "
                       "not finite (NaN or infinity)")  # fmt: skip
    cameras = json.loads((out / layout.CAMERAS_FILE).read_text())["cameras"]
    assert {c["extrinsics"]["reason"] for c in cameras} == {problem}
    assert not (out / layout.EXTRINSICS_DIR).exists()
    report = validate_episode(raw, out, ValidationThresholds())
    check = report.result("calibration_present")
    assert not check.passed and check.severity == "warning" and report.passed
    assert check.message.startswith("3 of 3 cameras uncalibrated (scene: calibration file ")
