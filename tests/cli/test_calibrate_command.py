"""`raiden calibrate`: what it stores and what it refuses to, with the capture replaced by
board views the simulator's geometric scene rendered (no rig is opened)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from raiden_platform.db.models import Calibration
from raiden_platform.kinematics.calibration import read_calibration
from raiden_platform.optics import Intrinsics
from raiden_platform.recording import calibration_capture
from raiden_platform.recording.calibration_capture import CalibrationPose, load_poses, save_poses
from tests.calibration.synthetic_rig import SIZE, SyntheticRig, make_rig

runner = CliRunner()


@pytest.fixture
def migrated_sqlite_url(sqlite_template: Path, tmp_path: Path) -> str:
    path = tmp_path / "raiden.db"
    shutil.copy(sqlite_template, path)
    return f"sqlite:///{path}"


@pytest.fixture(scope="module")
def synthetic() -> SyntheticRig:
    return make_rig(poses=6)


class _FakeCamera:
    def __init__(self, k: Any) -> None:
        self._k = k

    def intrinsics(self) -> Intrinsics:
        k = self._k
        return Intrinsics(SIZE[0], SIZE[1], k[0][0], k[1][1], k[0][2], k[1][2])


def _fake_rig(monkeypatch: pytest.MonkeyPatch, synthetic: SyntheticRig,
              observations: list[Any]) -> list[str]:  # fmt: skip
    homed: list[str] = []
    cameras = {n: _FakeCamera(d.camera_matrix.tolist()) for n, d in synthetic.detectors.items()}

    class Devices:
        def __init__(self) -> None:
            self.cameras = cameras

        def home_followers(self) -> None:
            homed.append("home")

    @contextmanager
    def open_rig(config: Any, **_: Any) -> Iterator[Devices]:
        assert config.cameras_in_own_process is False  # calibration grabs frames itself
        yield Devices()

    def capture(devices: Any, poses: Any, detectors: Any, **_: Any) -> list[Any]:
        # The command's own detectors must match the cameras it was given.
        assert set(detectors) == set(cameras)
        return observations

    import raiden_platform.rig_devices as rig_devices

    monkeypatch.setattr(rig_devices, "open_rig", open_rig)
    monkeypatch.setattr(calibration_capture, "capture", capture)
    return homed


def _poses_file(tmp_path: Path, count: int) -> Path:
    path = tmp_path / "poses.json"
    poses = [CalibrationPose(f"pose_{i}", {"left": (0.0,) * 7, "right": (0.1,) * 7})
             for i in range(count)]  # fmt: skip
    from raiden_platform.charuco import DEFAULT_BOARD

    save_poses(path, poses, DEFAULT_BOARD, ["scene", "left_wrist", "right_wrist"])
    return path


def test_a_good_calibration_is_written_and_stored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, synthetic: SyntheticRig,
    migrated_sqlite_url: str,
) -> None:  # fmt: skip
    homed = _fake_rig(monkeypatch, synthetic, synthetic.observations)
    monkeypatch.setenv("RAIDEN_DATABASE_URL", migrated_sqlite_url)
    out = tmp_path / "calibration_results.json"
    result = runner.invoke(app, ["calibrate", "--poses", str(_poses_file(tmp_path, 6)),
                                 "--output", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert homed == ["home"]
    calibration = read_calibration(out, cameras=["scene", "left_wrist", "right_wrist"])
    assert calibration.T_left_from_right is not None
    assert calibration.cameras["scene"].in_left_base
    assert calibration.cameras["left_wrist"].method is not None
    from sqlalchemy import create_engine

    with create_engine(migrated_sqlite_url).connect() as connection:
        rows = connection.execute(select(Calibration.data)).all()
    assert len(rows) == 1 and rows[0][0]["cameras"].keys() == {"scene", "left_wrist",
                                                               "right_wrist"}  # fmt: skip


def test_a_board_never_seen_names_the_poses_and_stores_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, synthetic: SyntheticRig,
    migrated_sqlite_url: str,
) -> None:  # fmt: skip
    blind = [type(o)(o.name, o.base_from_grasp, {**o.views, "right_wrist": None})
             for o in synthetic.observations]  # fmt: skip
    _fake_rig(monkeypatch, synthetic, blind)
    monkeypatch.setenv("RAIDEN_DATABASE_URL", migrated_sqlite_url)
    out = tmp_path / "calibration_results.json"
    result = runner.invoke(app, ["calibrate", "--poses", str(_poses_file(tmp_path, 6)),
                                 "--output", str(out)])  # fmt: skip
    assert result.exit_code == 2
    assert "right_wrist: saw the board at 0 poses" in result.output
    assert "did not: pose_0, pose_1" in result.output
    assert "Traceback" not in result.output
    assert not out.exists()
    from sqlalchemy import create_engine

    with create_engine(migrated_sqlite_url).connect() as connection:  # --store is the default
        assert connection.execute(select(Calibration.id)).all() == []


def test_reprojection_over_the_limit_is_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, synthetic: SyntheticRig
) -> None:
    _fake_rig(monkeypatch, synthetic, synthetic.observations)
    out = tmp_path / "calibration_results.json"
    result = runner.invoke(app, ["calibrate", "--poses", str(_poses_file(tmp_path, 6)),
                                 "--output", str(out), "--max-error-px", "0.01",
                                 "--no-store"])  # fmt: skip
    assert result.exit_code == 2 and "over the 0.01 px limit" in result.output
    assert not out.exists()


def test_pose_files_round_trip_and_bad_ones_are_one_line(tmp_path: Path) -> None:
    path = _poses_file(tmp_path, 3)
    poses, board = load_poses(path)
    assert [p.name for p in poses] == ["pose_0", "pose_1", "pose_2"]
    assert poses[1].joints["right"] == (0.1,) * 7 and board.squares_x == 9
    data = json.loads(path.read_text())
    data["poses"][1]["follower_l"] = [0.0, float("nan")]
    path.write_text(json.dumps(data))
    with pytest.raises(Exception, match=r"poses\[1\]\.follower_l: expected 6 or 7 numbers"):
        load_poses(path)
