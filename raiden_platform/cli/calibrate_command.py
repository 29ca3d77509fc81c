"""`raiden calibrate` and `raiden calibrate poses`: the pose list, then the calibration of every
wrist and scene camera (upstream's `rd record_calibration_poses` and `rd calibrate`, §7).

Heavy modules (OpenCV, MuJoCo, the rig) are imported inside the commands, so `raiden --help`
stays quick."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from raiden_platform.cli.devices_commands import RigOption
from raiden_platform.cli.output import info, stdout, table
from raiden_platform.cli.state import CliState
from raiden_platform.rig import DEFAULT_RIG_FILE, RigConfig, load_rig, resolve_rig_file

if TYPE_CHECKING:
    from raiden_platform.calibration.solve import RigSolution
    from raiden_platform.recording.calibration_capture import CalibrationPose

logger = logging.getLogger(__name__)
POSES_FILE = Path("calibration/calibration_poses.json")
RESULTS_FILE = Path("calibration/calibration_results.json")
TARGET_ROLES = ("scene", "left_wrist", "right_wrist")

app = typer.Typer(help="Calibrate the cameras against a ChArUco board (see docs/calibration.md).",
                  invoke_without_command=True, no_args_is_help=False)  # fmt: skip

PosesOption = Annotated[Path | None, typer.Option("--poses", help="Pose list (default: "
                        "<data_dir>/calibration/calibration_poses.json).")]  # fmt: skip


def register(parent: typer.Typer) -> None:
    parent.add_typer(app, name="calibrate")


def _poses_path(cli: CliState, given: Path | None) -> Path:
    return given if given is not None else cli.settings.data_dir / POSES_FILE


def _in_process_cameras(config: RigConfig) -> RigConfig:
    """Calibration grabs frames itself, so its cameras run in this process."""
    return config.model_copy(update={"cameras_in_own_process": False})


@app.command("poses")
def poses_command(
    ctx: typer.Context,
    rig: RigOption = DEFAULT_RIG_FILE,
    output: PosesOption = None,
    generate: Annotated[int | None, typer.Option("--generate", min=3, help="Simulated rig: "
                        "generate N poses where the wrist cameras see the board.")] = None,
    min_poses: Annotated[int, typer.Option("--min-poses", min=3)] = 5,
) -> None:  # fmt: skip
    """Record the pose list: move the followers with the leaders, press r (or the handle's
    top button) at each pose, d to delete the last, q to save. Only joints are stored."""
    from raiden_platform.charuco import DEFAULT_BOARD
    from raiden_platform.errors import UserError
    from raiden_platform.recording.calibration_capture import CalibrationPose, save_poses

    cli: CliState = ctx.obj
    config = load_rig(resolve_rig_file(rig))
    path = _poses_path(cli, output)
    targets = [c.name for c in config.cameras if c.role.value in TARGET_ROLES]
    if generate is not None:
        if not config.is_simulated:
            raise UserError("--generate is for the simulated rig; record poses on a real one")
        from raiden_platform.devices.sim.calibration_poses import board_views
        from raiden_platform.devices.sim.rig_scene import rig_geometry

        found = board_views(rig_geometry(config.simulation.seed), generate,
                            seed=config.simulation.seed)  # fmt: skip
        poses = [CalibrationPose(f"pose_{i}", {"left": tuple(p["follower_l"]),
                                               "right": tuple(p["follower_r"])})
                 for i, p in enumerate(found)]  # fmt: skip
    else:
        poses = _record_interactively(config, min_poses)
    save_poses(path, poses, DEFAULT_BOARD, targets)
    info(f"{len(poses)} calibration poses saved to {path}")


def _record_interactively(config: RigConfig, min_poses: int) -> list[CalibrationPose]:
    from raiden_platform.cli.terminal_keys import key_reader
    from raiden_platform.errors import UserError
    from raiden_platform.recording.calibration_capture import CalibrationPose
    from raiden_platform.rig_devices import open_rig

    poses: list[CalibrationPose] = []
    with open_rig(config, cameras=False) as devices, key_reader() as keys:
        if keys is None:
            raise UserError("recording poses needs a terminal (or --generate on the sim rig)")
        teleops = devices.teleops()
        for teleop in teleops:
            teleop.start()
        info("move the followers with the leaders; r records a pose, d deletes, q saves")
        try:
            while True:
                key = keys(0.1)
                if key == "r":
                    joints = {}
                    for arm in devices.followers():
                        seen = arm.get_observations()
                        grip = [] if seen.gripper_pos is None else [float(seen.gripper_pos[0])]
                        joints[arm.config.side.value] = (*map(float, seen.joint_pos), *grip)
                    poses.append(CalibrationPose(f"pose_{len(poses)}", joints))
                    info(f"pose_{len(poses) - 1} recorded ({len(poses)} in all)")
                elif key == "d" and poses:
                    poses.pop()
                    info(f"last pose deleted ({len(poses)} left)")
                elif key == "q" and (
                    len(poses) >= min_poses
                    or typer.confirm(
                        f"only {len(poses)} poses (at least {min_poses} advised); save?"
                    )
                ):
                    break
        finally:
            for teleop in teleops:
                teleop.stop()
            devices.home_followers()
    return poses


@app.callback()
def calibrate_command(
    ctx: typer.Context,
    rig: RigOption = DEFAULT_RIG_FILE,
    poses: PosesOption = None,
    output: Annotated[Path | None, typer.Option("--output", help="Result file (default: the "
                      "rig's calibration_file, else <data_dir>/calibration/"
                      "calibration_results.json).")] = None,
    max_error_px: Annotated[float, typer.Option("--max-error-px", min=0.01, help="Largest "
                            "reprojection error (px RMS) accepted.")] = 2.0,
    move_s: Annotated[float, typer.Option("--move-s", min=0.5)] = 3.0,
    settle_s: Annotated[float, typer.Option("--settle-s", min=0.0)] = 0.8,
    store: Annotated[bool, typer.Option("--store/--no-store", help="Also store the result "
                     "in the database's calibrations table.")] = True,
) -> None:  # fmt: skip
    """Move the followers through the pose list, find the board in every camera at each pose,
    solve hand-eye (wrist cameras), camera poses (scene cameras) and the left<->right base
    transform, and report per camera. A result is written only if every camera is usable."""
    if ctx.invoked_subcommand is not None:
        return
    from raiden_platform.calibration.detection import BoardDetector
    from raiden_platform.calibration.result import (
        failure_message,
        intrinsics_block,
        to_rig_calibration,
    )
    from raiden_platform.calibration.solve import solve_rig
    from raiden_platform.errors import CalibrationError
    from raiden_platform.kinematics.calibration import calibration_json, write_calibration
    from raiden_platform.recording.calibration_capture import capture, load_poses
    from raiden_platform.rig_devices import open_rig

    cli: CliState = ctx.obj
    config = load_rig(resolve_rig_file(rig))
    pose_list, board = load_poses(_poses_path(cli, poses))
    roles = {c.name: c.role.value for c in config.cameras if c.role.value in TARGET_ROLES}
    kinds = {c.name: c.type for c in config.cameras}
    info(f"calibrating {', '.join(roles)} at {len(pose_list)} poses on rig {config.name!r}...")
    with open_rig(_in_process_cameras(config)) as devices:
        detectors, intrinsics = {}, {}
        for name in roles:
            k = devices.cameras[name].intrinsics()
            detectors[name] = BoardDetector(board, k.matrix, k.coeffs)  # type: ignore[arg-type]
            source = f"{kinds[name]}_sdk_factory_calibration"
            intrinsics[name] = intrinsics_block(k.matrix, list(k.coeffs), (k.width, k.height),
                                                source)  # fmt: skip
        try:
            observations = capture(devices, pose_list, detectors, move_s=move_s,
                                   settle_s=settle_s)  # fmt: skip
        finally:
            devices.home_followers()
    solution = solve_rig(roles, detectors, observations, max_rms_px=max_error_px)
    _report(solution)
    if not solution.ok:
        raise CalibrationError(failure_message(solution))
    serials = {c.name: c.serial for c in config.cameras}
    result = to_rig_calibration(solution, board, serials=serials, intrinsics=intrinsics)
    path = output or config.calibration_file or cli.settings.data_dir / RESULTS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calibration(path, result)
    info(f"calibration written to {path}")
    if config.calibration_file is None or path != config.calibration_file:
        info(f"set calibration_file = {str(path)!r} in the rig config to use it when recording")
    if store:
        _store(cli, calibration_json(result))


def _store(cli: CliState, data: dict[str, object]) -> None:
    from raiden_platform.db import catalog
    from raiden_platform.db.engine import session_scope
    from raiden_platform.errors import RaidenError

    try:
        sessions = cli.sessions()
    except RaidenError as exc:
        logger.warning("calibration not stored in the database (%s); the file is written", exc)
        return
    with session_scope(sessions) as session:
        row = catalog.snapshot_calibration(session, data)
        info(f"calibration stored in the database (calibrations id {row.id}, "
             f"sha256 {row.sha256[:12]})")  # fmt: skip


def _report(solution: RigSolution) -> None:
    rows = []
    for name, camera in solution.cameras.items():
        error = "-" if camera.rms_px is None else f"{camera.rms_px:.3f}"
        rows.append((name, camera.kind, camera.reference_frame, error, len(camera.used),
                     len(camera.rejected), len(camera.missed_board), camera.method or "-",
                     camera.verdict))  # fmt: skip
    stdout.print(table("Calibration", ["camera", "kind", "frame", "reprojection px",
                                       "poses used", "rejected", "board not seen", "method",
                                       "verdict"], rows))  # fmt: skip
    if solution.left_base_from_right_base is not None:
        t = solution.left_base_from_right_base[:3, 3]
        info(f"right arm base in the left base: ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m")
