"""Calibration against the simulated rig's truth: wrist hand-eye, scene camera pose and the
left<->right base transform, as errors in mm and degrees, over several rig seeds.

For each seed: the simulator generates --poses calibration poses (devices/sim/
calibration_poses.py), the geometric scene renders each camera at 640x480 with sensor noise
from the followers' FK (the same code the sim cameras run), and calibration solves from the
detected boards and the FK grasp poses. No rig processes are started: the capture's motion
and timing are not part of this figure (`raiden calibrate` on the sim rig covers them).

Targets (issue 14): hand-eye <= 2 mm / 0.2 deg with 15 poses; scene camera <= 3 mm /
0.3 deg; left<->right base <= 3 mm / 0.3 deg.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ is a package there

from raiden_platform.calibration.transforms import invert, rotation_deg, translation_mm
from tests.fixtures.sim_calibration import UPSIDE_DOWN, solve_from_renders

TARGETS = {"hand_eye": (2.0, 0.2), "scene": (3.0, 0.3), "base": (3.0, 0.3)}


def run_seed(seed: int, poses: int) -> dict[str, tuple[float, float]]:
    solved = solve_from_renders(seed, poses)
    geometry, result = solved.geometry, solved.solution
    errors: dict[str, tuple[float, float]] = {}
    for side in ("left", "right"):
        name = f"{side}_wrist"
        estimate, truth = (
            result.cameras[name].transform,
            geometry.grasp_from_wrist_camera(side, UPSIDE_DOWN.get(name, False)),
        )
        assert estimate is not None, result.cameras[name].verdict
        errors[f"hand_eye_{side}"] = (
            translation_mm(estimate, truth),
            rotation_deg(estimate, truth),
        )
    world = geometry.world
    scene_truth = invert(world.world_from_base("left")) @ world.world_from_scene_camera("scene")
    scene = result.cameras["scene"].transform
    assert scene is not None
    errors["scene"] = (translation_mm(scene, scene_truth), rotation_deg(scene, scene_truth))
    base = result.left_base_from_right_base
    assert base is not None
    truth = world.left_base_from_right_base()
    errors["base"] = (translation_mm(base, truth), rotation_deg(base, truth))
    errors["rms_px_max"] = (max(c.rms_px or 0.0 for c in result.cameras.values()), 0.0)
    return errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--poses", type=int, default=15)
    parser.add_argument("--out", type=Path, default=Path("bench/results/calibration_bench.json"))
    args = parser.parse_args()
    began = time.monotonic()
    runs = {seed: run_seed(seed, args.poses) for seed in range(args.seeds)}
    summary: dict[str, Any] = {"poses": args.poses, "seeds": args.seeds, "runs": runs,
                               "wall_s": time.monotonic() - began}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2))
    print(f"\n{args.seeds} rig seeds, {args.poses} poses each, 640x480 with sensor noise\n")
    print("| quantity | worst mm | worst deg | median mm | median deg | target |")
    print("|---|---|---|---|---|---|")
    for key in ("hand_eye_left", "hand_eye_right", "scene", "base"):
        mm = [r[key][0] for r in runs.values()]
        deg = [r[key][1] for r in runs.values()]
        target = TARGETS["hand_eye" if key.startswith("hand_eye") else key]
        print(f"| {key} | {max(mm):.3f} | {max(deg):.4f} | {np.median(mm):.3f} | "
              f"{np.median(deg):.4f} | <= {target[0]} mm / {target[1]} deg |")  # fmt: skip
    worst_px = max(r["rms_px_max"][0] for r in runs.values())
    print(f"\nworst reprojection error of a camera: {worst_px:.3f} px RMS")


if __name__ == "__main__":
    main()
