"""Per-frame wrist extrinsics of a recorded episode against the simulator's truth (issue 14):
the board's ChArUco corners projected with the episode's `extrinsics/<camera>.npy` and `K`
land where the simulator drew them. One short episode on the geometric simulated rig
(tests/fixtures/extrinsics_truth.py says how the truth is kept), converted twice: with the
simulator's true mounts and bases as the calibration, and with what calibration solves from
rendered board views (tests/fixtures/sim_calibration.py). bench/extrinsics_bench.py measures
the same figures over longer episodes."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.conversion import layout
from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.devices.sim.rig_scene import rig_geometry
from raiden_platform.devices.sim.world import RigGeometry
from tests.fixtures.calibration_files import calibrate_raw
from tests.fixtures.episodes import record_episodes
from tests.fixtures.extrinsics_truth import (
    CaptureLog,
    CornerErrors,
    board_rig,
    calm_person,
    corner_errors,
    drawn_against_true_rad,
    held_frames,
    perturbed,
    pooled,
    recorder_lag_ms,
)
from tests.fixtures.sim_calibration import solve_from_renders, true_calibration

logger = logging.getLogger(__name__)
SEED = 0
WRISTS = ("left_wrist", "right_wrist")
TARGET_P99_PX = 1.5
#: Against the drawing, the median too: what is left there is the joints' 16-bit encoding
#: (0.09-0.12 px). Recorded joints stamped when read rather than when the motors answered,
#: a camera drawing extrapolated feedback, or feedback read at the bottom of its encoder
#: step all put it at 0.18-1.9 px (docs/benchmarks.md, "Per-frame wrist extrinsics").
DRAWN_P50_PX = 0.2
#: The recorded joints' best-fitting time shift against the motor simulator's (0.25 ms steps;
#: 1.5-2.5 ms when a sample was stamped as the recorder read it).
MAX_LAG_MS = 0.5
#: The share of a wrist camera's frames a loaded machine may draw with some follower motor
#: held at its last answer (the camera gave up waiting after MAX_WAIT_S, or a follower was
#: starved past IDLE_NS): those are left out of the comparisons with the drawing.
MAX_HELD_SHARE = 0.05


@dataclass(frozen=True)
class Converted:
    raw: Path
    processed: Path


@dataclass(frozen=True)
class Episode:
    log: CaptureLog
    geometry: RigGeometry
    true_mounts: Converted
    calibrated: Converted

    def errors(self, which: Converted, camera: str,
               extrinsics: np.ndarray | None = None) -> CornerErrors:  # fmt: skip
        return corner_errors(which.processed, which.raw, camera, self.log, self.geometry,
                             extrinsics)  # fmt: skip


def _p(frames: list[np.ndarray], q: float) -> float:
    return float(np.percentile(pooled(frames), q))


def _report(label: str, camera: str, errors: CornerErrors) -> None:
    figures = ", ".join(f"{name} p50 {_p(frames, 50):.3f} p99 {_p(frames, 99):.3f}"
                        for name, frames in errors.items())  # fmt: skip
    logger.info("%s %s (px): %s", camera, label, figures)


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Episode:
    root = tmp_path_factory.mktemp("extrinsics-truth")
    config = board_rig(SEED)
    log = CaptureLog(config)
    with log.installed(), calm_person():
        recorded = record_episodes(root / "rec", config=config, episodes=1, duration_s=2.0)
    geometry = rig_geometry(SEED)
    solved = solve_from_renders(SEED, poses=15)
    assert solved.solution.ok, {n: c.verdict for n, c in solved.solution.cameras.items()}
    converted = {}
    for label, calibration in (("true", true_calibration(geometry)),
                               ("calibrated", solved.calibration())):  # fmt: skip
        raw = recorded.copy_to(root / label)[0]
        calibrate_raw(raw, calibration)
        out = root / label / "processed" / raw.name
        assert convert_episode(raw, out).frames >= 20  # a loaded machine drops slots
        converted[label] = Converted(raw, out)
    return Episode(log, geometry, converted["true"], converted["calibrated"])


@pytest.mark.parametrize("camera", WRISTS)
def test_every_frame_has_the_board_in_view(episode: Episode, camera: str) -> None:
    errors = episode.errors(episode.true_mounts, camera)
    assert all(len(frame) >= 20 for frame in errors["drawn"]), [len(f) for f in errors["drawn"]]


@pytest.mark.parametrize("side", ("left", "right"))
def test_recorded_joints_are_stamped_when_the_arm_was_there(episode: Episode, side: str
                                                            ) -> None:  # fmt: skip
    lag_ms = recorder_lag_ms(episode.true_mounts.raw, episode.log, side)
    assert abs(lag_ms) <= MAX_LAG_MS, f"recorded joints {lag_ms:+.2f} ms late"


@pytest.mark.parametrize("camera", WRISTS)
def test_the_simulator_draws_the_arm_where_it_was_at_the_capture(episode: Episode,
                                                                 camera: str) -> None:  # fmt: skip
    """The joints a frame was drawn with are the motor simulator's at the frame's capture
    instant, however late the camera's thread ran (not feedback moved on by its velocity)."""
    processed = episode.true_mounts.processed
    difference_rad = drawn_against_true_rad(processed, camera, episode.log)
    held = held_frames(processed, camera, episode.log)
    logger.info("%s: %d of %d frames drawn with a motor held", camera, held.sum(), len(held))
    assert held.mean() <= MAX_HELD_SHARE, f"{held.sum()} of {len(held)} frames drawn held"
    exact = difference_rad[~held]
    # 1 urad: the truth's float64 host times (256 ns steps) against the rings' int64 ones;
    # extrapolated feedback was 0.5 mrad off at the median.
    assert len(exact) >= 20 and exact.max() <= 1e-6, exact.max()


@pytest.mark.parametrize("camera", WRISTS)
def test_true_mounts_put_the_corners_where_the_simulator_drew_them(
    episode: Episode, camera: str
) -> None:
    """With the true mounts, what is left against the recorded joints is conversion's own:
    the frame's time on the robot clock, the joints' interpolation there, the turn, the
    chain's composition. Against the simulator's drawing, also how far the recorded joints
    are from the arm's true ones (their encoding; docs/benchmarks.md has the figures)."""
    errors = episode.errors(episode.true_mounts, camera)
    _report("true mounts", camera, errors)
    assert _p(errors["measured"], 99) <= 0.5
    assert _p(errors["drawn"], 99) <= TARGET_P99_PX
    assert _p(errors["drawn"], 50) <= DRAWN_P50_PX


@pytest.mark.parametrize("camera", WRISTS)
def test_calibrated_extrinsics_put_the_corners_within_1_5_px_of_the_drawing(
    episode: Episode, camera: str
) -> None:
    """Issue 14's target: p99 <= 1.5 px against where the simulator drew the board's corners
    (and against the board drawn at the recorded joints of each frame's capture time)."""
    errors = episode.errors(episode.calibrated, camera)
    _report("calibrated", camera, errors)
    assert _p(errors["measured"], 99) <= TARGET_P99_PX
    assert _p(errors["drawn"], 99) <= TARGET_P99_PX
    assert _p(errors["drawn"], 50) <= DRAWN_P50_PX


@pytest.mark.parametrize("camera", WRISTS)
def test_a_millimetre_and_a_fifth_of_a_degree_off_would_fail(episode: Episode, camera: str) -> None:
    """The measure can fail: every camera pose moved 1 mm and turned 0.2 deg exceeds it."""
    which = episode.calibrated
    extrinsics = np.load(which.processed / layout.EXTRINSICS_DIR / f"{camera}.npy")
    errors = episode.errors(which, camera, perturbed(extrinsics, mm=1.0, deg=0.2))
    _report("calibrated, 1 mm / 0.2 deg off", camera, errors)
    assert _p(errors["measured"], 99) > TARGET_P99_PX
    unperturbed = episode.errors(which, camera)
    assert _p(errors["drawn"], 50) > _p(unperturbed["drawn"], 50) + 1.0
