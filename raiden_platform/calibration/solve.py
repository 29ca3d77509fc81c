"""A whole rig's calibration from board views at a list of poses: hand-eye per wrist camera,
the left<->right base transform from both wrists, and each scene camera's pose (in the left
arm's base when the left wrist is calibrated, else in the board's frame).

Each camera gets a verdict: `ok`, or why not (too few poses saw the board; reprojection error
over threshold). Nothing here raises for a bad calibration: the report says what happened,
and the command decides what to store.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from raiden_platform.calibration.detection import BoardDetector, BoardView
from raiden_platform.calibration.hand_eye import MIN_POSES, solve_hand_eye
from raiden_platform.calibration.transforms import Transform, invert, mean_transform

WRIST_ROLES = {"left_wrist": "left", "right_wrist": "right"}
#: The largest reprojection error (px RMS) a stored calibration may have.
MAX_RMS_PX = 2.0


@dataclass(frozen=True, slots=True)
class PoseObservation:
    """What one pose gave: the grasp site's pose per arm (base frame, from FK of the measured
    joints) and each camera's view of the board (None: not seen)."""

    name: str
    base_from_grasp: Mapping[str, Transform]
    views: Mapping[str, BoardView | None]


@dataclass(frozen=True, slots=True)
class CameraSolution:
    name: str
    role: str
    kind: str  # "hand_eye" or "scene"
    #: hand_eye: grasp_from_camera (camera -> grasp site); scene: reference_from_camera.
    transform: Transform | None
    reference_frame: str  # "grasp_site", "left_arm_base" or "board"
    rms_px: float | None
    saw_board: tuple[str, ...]  # pose names
    missed_board: tuple[str, ...]
    rejected: tuple[str, ...] = ()
    method: str | None = None
    method_rms_px: dict[str, float] = field(default_factory=dict)
    problem: str | None = None  # None: usable

    @property
    def verdict(self) -> str:
        return "ok" if self.problem is None else self.problem

    @property
    def used(self) -> tuple[str, ...]:
        return tuple(p for p in self.saw_board if p not in self.rejected)


@dataclass(frozen=True, slots=True)
class RigSolution:
    cameras: dict[str, CameraSolution]
    #: Right base -> left base (maps right-base coordinates into the left base), if solved.
    left_base_from_right_base: Transform | None
    observations: tuple[PoseObservation, ...]

    @property
    def poses(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.observations)

    @property
    def ok(self) -> bool:
        return all(c.problem is None for c in self.cameras.values())


def _unusable(name: str, role: str, kind: str, saw: list[str], missed: list[str],
              problem: str) -> CameraSolution:  # fmt: skip
    frame = "grasp_site" if kind == "hand_eye" else "board"
    return CameraSolution(name, role, kind, None, frame, None, tuple(saw), tuple(missed),
                             problem=problem)  # fmt: skip


def _sightings(name: str, observations: Sequence[PoseObservation]) -> tuple[list[str], list[str]]:
    saw = [o.name for o in observations if o.views.get(name) is not None]
    return saw, [o.name for o in observations if o.views.get(name) is None]


def _check_rms(result: CameraSolution, max_rms_px: float) -> CameraSolution:
    if result.rms_px is not None and result.rms_px > max_rms_px:
        problem = f"reprojection error {result.rms_px:.2f} px over the {max_rms_px:.2f} px limit"
        return _replace_problem(result, problem)
    return result


def _replace_problem(result: CameraSolution, problem: str) -> CameraSolution:
    return CameraSolution(result.name, result.role, result.kind, result.transform,
                             result.reference_frame, result.rms_px, result.saw_board,
                             result.missed_board, result.rejected, result.method,
                             result.method_rms_px, problem)  # fmt: skip


def solve_rig(
    roles: Mapping[str, str],
    detectors: Mapping[str, BoardDetector],
    observations: Sequence[PoseObservation],
    max_rms_px: float = MAX_RMS_PX,
) -> RigSolution:
    """`roles`: camera name -> role (scene, left_wrist, right_wrist)."""
    cameras: dict[str, CameraSolution] = {}
    board_in_base: dict[str, Transform] = {}
    for name, role in roles.items():
        side = WRIST_ROLES.get(role)
        if side is None:
            continue
        saw, missed = _sightings(name, observations)
        pairs = [(o.views[name], o.base_from_grasp[side], o.name) for o in observations
                 if o.views.get(name) is not None and side in o.base_from_grasp]  # fmt: skip
        if len(pairs) < MIN_POSES:
            problem = f"saw the board at {len(pairs)} poses, needs {MIN_POSES}"
            cameras[name] = _unusable(name, role, "hand_eye", saw, missed, problem)
            continue
        views = [v for v, _, _ in pairs if v is not None]
        solved = solve_hand_eye(detectors[name], views, [g for _, g, _ in pairs])
        board_in_base[side] = solved.base_from_board
        cameras[name] = _check_rms(CameraSolution(
            name, role, "hand_eye", solved.grasp_from_camera, "grasp_site", solved.rms_px,
            tuple(saw), tuple(missed), tuple(pairs[i][2] for i in solved.rejected),
            solved.method, solved.method_rms_px,
        ), max_rms_px)  # fmt: skip
    left_from_right = None
    if "left" in board_in_base and "right" in board_in_base:
        left_from_right = board_in_base["left"] @ invert(board_in_base["right"])
    for name, role in roles.items():
        if role in WRIST_ROLES:
            continue
        cameras[name] = _solve_scene(name, role, detectors[name], observations,
                                     board_in_base.get("left"), max_rms_px)  # fmt: skip
    return RigSolution(cameras, left_from_right, tuple(observations))


def _solve_scene(name: str, role: str, detector: BoardDetector,
                 observations: Sequence[PoseObservation], left_base_from_board: Transform | None,
                 max_rms_px: float) -> CameraSolution:  # fmt: skip
    """A fixed camera sees the fixed board: average its views' board poses (arms in the way
    change which corners it sees, not where the board is)."""
    saw, missed = _sightings(name, observations)
    views = [v for o in observations if (v := o.views.get(name)) is not None]
    if len(views) < MIN_POSES:
        return _unusable(name, role, "scene", saw, missed,
                         f"saw the board at {len(views)} poses, needs {MIN_POSES}")  # fmt: skip
    camera_from_board = mean_transform([v.camera_from_board for v in views])
    rms = float(np.sqrt(np.mean([
        detector.reprojection_rms(v.ids, v.pixels, camera_from_board) ** 2 for v in views
    ])))  # fmt: skip
    if left_base_from_board is not None:
        transform, frame = left_base_from_board @ invert(camera_from_board), "left_arm_base"
    else:
        transform, frame = invert(camera_from_board), "board"
    return _check_rms(CameraSolution(name, role, "scene", transform, frame, rms, tuple(saw),
                                        tuple(missed)), max_rms_px)  # fmt: skip
