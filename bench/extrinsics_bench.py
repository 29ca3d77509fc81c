"""Per-frame wrist extrinsics of a recorded episode against the simulator's truth (issue 14's
target: the board's corners through extrinsics/<camera>.npy and K within 1.5 px p99 of where
the simulator drew them).

Records one episode of --duration on the geometric simulated rig described in
tests/fixtures/extrinsics_truth.py (the same rig and truth as
tests/conversion/test_extrinsics_truth.py), converts it with the simulator's true mounts
and with a calibration solved from --poses rendered board views, and reports per wrist
camera the pixel error of the episode's extrinsics against three references: the joints
the simulator drew the frame with, the motor simulator's true joints at the capture
instant, and the recorded joints there. Also: how far the recorded joints lag the motor
simulator's (the time shift that fits them best), which is what separates the last two.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ is a package there

from raiden_platform.conversion import layout
from raiden_platform.conversion.pipeline import ConversionOptions, convert_episode
from raiden_platform.devices.sim.rig_scene import rig_geometry
from tests.fixtures.calibration_files import calibrate_raw
from tests.fixtures.episodes import record_episodes
from tests.fixtures.extrinsics_truth import (
    CaptureLog,
    board_rig,
    calm_person,
    corner_errors,
    perturbed,
    pooled,
    recorder_lag_ms,
)
from tests.fixtures.sim_calibration import solve_from_renders, true_calibration

WRISTS = ("left_wrist", "right_wrist")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--poses", type=int, default=15)
    parser.add_argument("--max-gap-ms", type=float, default=200.0,
                        help="robot-data gap conversion accepts (its default is 50)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("bench/results/extrinsics_bench.json"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    root = Path(tempfile.mkdtemp(prefix="extrinsics-bench-"))
    config = board_rig(args.seed)
    log = CaptureLog(config)
    with log.installed(), calm_person():
        recorded = record_episodes(root / "rec", config=config, episodes=1,
                                   duration_s=args.duration)  # fmt: skip
    geometry = rig_geometry(args.seed)
    began = time.monotonic()
    solved = solve_from_renders(args.seed, args.poses)
    solve_s = time.monotonic() - began
    results: dict[str, Any] = {"duration_s": args.duration, "seed": args.seed,
                               "poses": args.poses, "solve_s": solve_s, "cases": {}}  # fmt: skip
    print(f"\n{args.duration:.0f} s episode, seed {args.seed}; calibration from {args.poses} "
          "rendered poses\n")  # fmt: skip
    print("| case | camera | frames | corners | reference | p50 px | p99 px | max px |")
    print("|---|---|---|---|---|---|---|---|")
    for label, calibration in (("true mounts", true_calibration(geometry)),
                               ("calibrated", solved.calibration())):  # fmt: skip
        raw = recorded.copy_to(root / label.replace(" ", "_"))[0]
        calibrate_raw(raw, calibration)
        out = raw.parent.parent.parent / "processed" / raw.name
        # A loaded machine stalls the recorder: a gap is the joints' problem, not the chain's.
        convert_episode(raw, out, ConversionOptions(max_robot_gap_ms=args.max_gap_ms))
        for camera in WRISTS:
            cases = {label: corner_errors(out, raw, camera, log, geometry)}
            if label == "calibrated":
                extrinsics = np.load(out / layout.EXTRINSICS_DIR / f"{camera}.npy")
                cases["calibrated, 1 mm / 0.2 deg off"] = corner_errors(
                    out, raw, camera, log, geometry, perturbed(extrinsics, 1.0, 0.2)
                )
            for case, errors in cases.items():
                for reference, frames in errors.items():
                    px = pooled(frames)
                    row = {"frames": len(frames), "corners": int(px.size),
                           "p50": float(np.percentile(px, 50)),
                           "p99": float(np.percentile(px, 99)), "max": float(px.max())}  # fmt: skip
                    results["cases"].setdefault(case, {}).setdefault(camera, {})[reference] = row
                    print(f"| {case} | {camera} | {row['frames']} | {row['corners']} | "
                          f"{reference} | {row['p50']:.3f} | {row['p99']:.3f} | "
                          f"{row['max']:.3f} |")  # fmt: skip
    raw = recorded.raw_dirs[0]
    lags = {side: recorder_lag_ms(raw, log, side) for side in ("left", "right")}
    results["recorder_lag_ms"] = lags
    print(f"\nrecorded joints against the motor simulator's: best fit when shifted by "
          f"{lags['left']:+.2f} ms (left), {lags['right']:+.2f} ms (right)")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
