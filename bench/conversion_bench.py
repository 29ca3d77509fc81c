"""Conversion benchmark: our pipeline against the PNG encoder ceiling and the upstream strategy.

Records one episode on the simulated rig (three 640x480 cameras at 30 fps, `config/rig.sim.toml`),
then, side by side in one run:

1. end to end: `convert_episode` in a child process (wall time, peak RSS), three ways:
   as configured by default (PNGs the recording stores are written as they are where nothing
   changes them); with depth re-encoded as a real D4xx's depth must be (it is not registered
   to colour: decoded, aligned, encoded; the alignment's own cost is not in this figure, the
   sim's depth needs none); and re-encoding everything (`keep_source_png=False`);
2. ceiling: `cv2.imencode` of the same episode's frames (a sample decoded into memory first)
   with the same PNG parameters, on every core, in a tight loop;
3. upstream: the upstream converter's strategy on the same frames: sequential, colour with
   `cv2.imwrite` defaults, depth with `np.savez_compressed` per frame;
4. PNG parameters: time and size per frame for each compression level and strategy;
5. imported: the same recording in the upstream toolkit's layout (its metadata only, robot
   data on host time), registered with `raiden register --import`, converted side by side
   with the native episode (alternating, best of `--repeats`); the ratio of throughputs;
6. kinematics: the forward kinematics conversion does (both arms' grasp site, measured and
   commanded, on the grid, plus two wrist cameras at their frame times), best of
   `--repeats`, against that episode's end-to-end conversion time.

    python bench/conversion_bench.py --duration 60
    python bench/conversion_bench.py --duration 20 --only-imported
    python bench/conversion_bench.py --duration 60 --only-kinematics
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from raiden_platform.conversion.readers.realsense_frames import RealSenseReader  # noqa: E402
from raiden_platform.conversion.readers.realsense_reader import read_realsense_frames  # noqa: E402
from raiden_platform.conversion.writers import encode_png, png_params  # noqa: E402

CAMERAS = ("scene", "left_wrist", "right_wrist")


def _raiden(env: dict[str, str], *args: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "raiden_platform.cli", *args],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )


def bench_env(work: Path) -> dict[str, str]:
    """The environment of a bench's own data dir and SQLite database under `work`."""
    return {
        **os.environ,
        "RAIDEN_DATA_DIR": str(work / "data"),
        "RAIDEN_DATABASE_URL": f"sqlite:///{work / 'bench.db'}",
    }


def record(work: Path, duration_s: float, noisy: bool) -> Path:
    """One episode of `duration_s` on the simulated rig (its cameras with sensor noise if
    `noisy`) into `work`'s data dir; returns the raw episode's directory."""
    rig = ROOT / "config" / "rig.sim.toml"
    if noisy:  # real cameras' frames are noisy, which makes every codec slower
        rig = work / "rig.noisy.toml"
        text = (ROOT / "config" / "rig.sim.toml").read_text()
        rig.write_text(text.replace("[[cameras]]\n", "[[cameras]]\nsensor_noise = true\n"))
    env = bench_env(work)
    _raiden(env, "db", "upgrade")
    _raiden(env, "task", "add", "bench", "-i", "benchmark episode")
    _raiden(env, "teacher", "add", "bench")
    _raiden(
        env,
        "record",
        "--rig",
        str(rig),
        "--task",
        "bench",
        "--teacher",
        "bench",
        "--episodes",
        "1",
        "--duration",
        str(duration_s),
        "--verdict",
        "success",
    )
    return work / "data" / "raw" / "bench" / "0000"


_CHILD = """
import json, resource, sys, time
from pathlib import Path
from raiden_platform.conversion.pipeline import ConversionOptions, convert_episode
from raiden_platform.conversion.readers.realsense_frames import RealSenseReader
raw, out, max_gap_ms, mode = Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
if mode == "depth":  # as if depth were not registered to colour (a real D4xx)
    RealSenseReader._depth_png_is_output = lambda self, depth: False
started = time.perf_counter()
# A loaded 2-core VM can stall the recorder past the 50 ms gap check; speed is measured here.
options = ConversionOptions(max_robot_gap_ms=max_gap_ms, keep_source_png=mode != "none")
result = convert_episode(raw, out, options, force=True)
print(json.dumps({"seconds": time.perf_counter() - started, "grid_frames": result.frames,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

#: End-to-end variants: (child mode, what it shows).
VARIANTS = {
    "kept": "default: stored PNGs written as they are where unchanged",
    "depth": "depth re-encoded, as a D4xx's (alignment cost not included)",
    "none": "everything re-encoded (keep_source_png = false)",
}


def end_to_end(raw: Path, out: Path, max_gap_ms: float, mode: str) -> dict[str, float]:
    child = subprocess.run(
        [sys.executable, "-c", _CHILD, str(raw), str(out), str(max_gap_ms), mode],
        capture_output=True,
        text=True,
    )
    if child.returncode:
        sys.exit(f"conversion failed: {child.stderr.strip().splitlines()[-1]}")
    measured: dict[str, float] = json.loads(child.stdout.strip().splitlines()[-1])
    return measured


def load_sample(raw: Path, per_camera: int) -> list[tuple[np.ndarray, np.ndarray]]:
    pairs = []
    for camera in CAMERAS:
        with RealSenseReader(raw / "cameras" / f"{camera}.db3") as reader:
            for frame in reader.frames():
                assert frame.depth_mm is not None
                pairs.append((frame.color, frame.depth_mm.copy()))
                if len(pairs) % per_camera == 0:
                    break
    return pairs


def ceiling(pairs: list[tuple[np.ndarray, np.ndarray]], rounds: int) -> float:
    """Frame pairs (colour + depth) encoded per second on every core."""

    def encode(pair: tuple[np.ndarray, np.ndarray]) -> int:
        return len(encode_png(pair[0], rgb=True)) + len(encode_png(pair[1], rgb=False))

    with ThreadPoolExecutor(os.cpu_count() or 2) as pool:
        started = time.perf_counter()
        for _ in range(rounds):
            list(pool.map(encode, pairs))
        return rounds * len(pairs) / (time.perf_counter() - started)


def _payloads(raw: Path, per_camera: int) -> list[tuple[bytes, bytes]]:
    """The PNG payloads of the first frames as the recording stores them (colour, depth)."""
    pairs = []
    for camera in CAMERAS:
        with sqlite3.connect(raw / "cameras" / f"{camera}.db3") as db:
            blobs = {
                kind: [
                    row[0]
                    for row in db.execute(
                        "SELECT m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
                        " WHERE t.name LIKE ? ORDER BY m.timestamp LIMIT ?",
                        (f"%{kind}_0/image/data%", per_camera),
                    )
                ]
                for kind in ("Color", "Depth")
            }
        pairs += [
            (c[c.find(b"\x89PNG") :], d[d.find(b"\x89PNG") :])
            for c, d in zip(blobs["Color"], blobs["Depth"], strict=False)
        ]
    return pairs


def decode_encode_ceiling(payloads: list[tuple[bytes, bytes]], rounds: int) -> float:
    """Frame pairs per second for the codec work that cannot be avoided: decode the stored
    PNGs and encode the output PNGs, on every core (feasibility.md §7's fair ceiling)."""

    def work(pair: tuple[bytes, bytes]) -> int:
        color = cv2.imdecode(np.frombuffer(pair[0], np.uint8), cv2.IMREAD_UNCHANGED)
        depth = cv2.imdecode(np.frombuffer(pair[1], np.uint8), cv2.IMREAD_UNCHANGED)
        return len(encode_png(color, rgb=True)) + len(encode_png(depth, rgb=False))

    with ThreadPoolExecutor(os.cpu_count() or 2) as pool:
        started = time.perf_counter()
        for _ in range(rounds):
            list(pool.map(work, payloads))
        return rounds * len(payloads) / (time.perf_counter() - started)


def upstream(raw: Path, work: Path, per_camera: int) -> float:
    """Seconds per frame pair, upstream style: the SDK decodes both streams, then imwrite
    and savez_compressed, one frame after the other."""
    work.mkdir(parents=True, exist_ok=True)
    done = 0
    started = time.perf_counter()
    for camera in CAMERAS:
        frames = read_realsense_frames(raw / "cameras" / f"{camera}.db3")
        latest: dict[str, np.ndarray] = {}
        for frame in frames:
            assert frame.data is not None
            latest[frame.stream] = frame.data
            if len(latest) < 2:  # a pair once both streams have delivered a frame
                continue
            cv2.imwrite(str(work / f"{camera}_{done:010d}.png"), latest.pop("color")[..., ::-1])
            np.savez_compressed(work / f"{camera}_{done:010d}.npz", depth=latest.pop("depth"))
            done += 1
            if done % per_camera == 0:
                frames.close()
                break
    return (time.perf_counter() - started) / done


def png_table(pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[dict[str, float | str]]:
    """Level x strategy x filter on a sample of the frames, one thread, checked lossless."""
    sample = pairs[:: max(1, len(pairs) // 40)]
    strategies = {
        "default": cv2.IMWRITE_PNG_STRATEGY_DEFAULT,
        "rle": cv2.IMWRITE_PNG_STRATEGY_RLE,
        "huffman": cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
    }
    filters = {
        "adaptive": None,
        "none": cv2.IMWRITE_PNG_FILTER_NONE,
        "sub": cv2.IMWRITE_PNG_FILTER_SUB,
        "up": cv2.IMWRITE_PNG_FILTER_UP,
        "paeth": cv2.IMWRITE_PNG_FILTER_PAETH,
    }
    combos = [(1, s, f) for s in strategies for f in filters]
    combos += [(level, "default", "adaptive") for level in (0, 3, 6)]
    combos += [(level, "rle", "sub") for level in (0, 3, 6, 9)]
    rows: list[dict[str, float | str]] = []
    for level, strategy, filter_name in combos:
        params = [
            cv2.IMWRITE_PNG_COMPRESSION,
            level,
            cv2.IMWRITE_PNG_STRATEGY,
            strategies[strategy],
        ]
        if filters[filter_name] is not None:
            params += [cv2.IMWRITE_PNG_FILTER, int(filters[filter_name] or 0)]
        row: dict[str, float | str] = {"level": level, "strategy": strategy, "filter": filter_name}
        for kind, index, bgr in (("color", 0, True), ("depth", 1, False)):
            images = [
                np.ascontiguousarray(p[index][..., ::-1] if bgr else p[index]) for p in sample
            ]
            started = time.perf_counter()
            encoded = [cv2.imencode(".png", image, params)[1] for image in images]
            row[f"{kind}_ms"] = (time.perf_counter() - started) / len(images) * 1e3
            row[f"{kind}_kb"] = sum(len(e) for e in encoded) / len(images) / 1e3
            assert np.array_equal(cv2.imdecode(encoded[0], cv2.IMREAD_UNCHANGED), images[0])
        rows.append(row)
    return rows


def sync_figures(raw: Path, out: Path, every: int = 10) -> dict[str, float]:
    """Cam-to-cam sync error from lowdim.npz, and how far each output timestamp is from the
    true capture time the simulated camera drew into the frame (sampled every `every`)."""
    from raiden_platform.clocks import fit_clock
    from raiden_platform.devices.timecode import read_timecode

    metadata = json.loads((raw / "metadata.json").read_text())
    reference = fit_clock([tuple(s) for s in metadata["clock_offset_samples"]["scene"]])
    cameras = json.loads((out / "cameras.json").read_text())["cameras"]
    sync_errors, stamp_errors = [], []
    with np.load(out / "lowdim.npz") as lowdim:
        for camera in cameras:
            sync_errors.append(np.abs(lowdim[f"sync_error_ns_{camera['name']}"]))
    for camera in cameras:
        host = reference.to_host(np.load(out / "timestamps" / f"{camera['name']}.npy"))
        for i in range(0, len(host), every):
            image = cv2.imread(str(out / "rgb" / camera["name"] / f"{i:06d}.png"))[..., ::-1]
            if camera["rotation_deg"] == 180:
                image = image[::-1, ::-1]
            truth = read_timecode(np.ascontiguousarray(image))
            if truth is not None:
                stamp_errors.append(abs(int(host[i]) - truth))
    sync = np.concatenate(sync_errors)
    return {
        "sync_p99_ms": float(np.percentile(sync, 99)) / 1e6,
        "sync_max_ms": float(sync.max()) / 1e6,
        "stamp_p99_ms": float(np.percentile(stamp_errors, 99)) / 1e6,
        "stamp_max_ms": float(max(stamp_errors)) / 1e6,
        "stamp_samples": len(stamp_errors),
        "dropped_slots": json.loads((out / "metadata.json").read_text())["sync"]["dropped_slots"],
    }


def imported_row(raw: Path, work: Path, max_gap_ms: float, repeats: int) -> dict[str, float]:
    """Native and imported conversion of one recording, alternating; best seconds of each."""
    from tests.fixtures.upstream import make_upstream_episode

    upstream_root = work / "upstream-layout"
    make_upstream_episode(raw, upstream_root, "bench_imported", 0)
    _raiden(bench_env(work), "register", "--import", str(upstream_root))
    pointer = work / "data" / "raw" / "bench_imported" / "0000"
    best = {"native": float("inf"), "imported": float("inf")}
    for _ in range(repeats):
        for name, source in (("native", raw), ("imported", pointer)):
            run = end_to_end(source, work / f"processed-{name}" / "0000", max_gap_ms, "kept")
            best[name] = min(best[name], run["seconds"])
    return best


def kinematics_row(raw: Path, repeats: int, fps: float = 30.0) -> tuple[float, int]:
    """Seconds of the FK a conversion of `raw` does at `fps` over the whole robot recording
    (both arms measured and commanded, a wrist camera per arm), best of `repeats`; rows."""
    from raiden_platform.conversion.align import align
    from raiden_platform.conversion.inputs import joint_keys, load_raw_episode, load_robot_data
    from raiden_platform.kinematics.model import ArmKinematics

    episode = load_raw_episode(raw)
    robot = load_robot_data(episode)
    times = robot["timestamps"].astype(np.int64)
    grid = np.arange(times[0], times[-1], round(1e9 / fps), dtype=np.int64)
    resampled = align(robot, grid)
    joints = [resampled[k][:, :6] for f in episode.followers for k in joint_keys(f)]
    joints += joints[::2]  # a wrist camera per arm, at its own frame times: as many rows
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        arm = ArmKinematics.from_model()
        for q in joints:
            arm.grasp_poses(q)
        best = min(best, time.perf_counter() - started)
    return best, len(grid)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="episode length, s")
    parser.add_argument("--sample", type=int, default=300, help="frames per camera held in memory")
    parser.add_argument("--raw", type=Path, help="an existing raw episode instead of recording")
    parser.add_argument("--clean", action="store_true", help="record without sensor noise")
    parser.add_argument("--work", type=Path, help="keep the recording and outputs here")
    parser.add_argument(
        "--max-gap-ms",
        type=float,
        default=200.0,
        help="robot gap the conversion accepts (the pipeline's default is 50)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="imported-row alternations")
    parser.add_argument("--only-imported", action="store_true", help="only the imported row")
    parser.add_argument("--only-kinematics", action="store_true", help="only the FK row")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="raiden-conv-bench-") as tmp:
        work = args.work or Path(tmp)
        raw = args.raw or record(work, args.duration, noisy=not args.clean)
        frames = sum(json.loads((raw / "metadata.json").read_text())["camera_frames"].values())
        if args.only_kinematics:
            run = end_to_end(raw, work / "processed-kept" / "0000", args.max_gap_ms, "kept")
            fk_s, rows = kinematics_row(raw, args.repeats)
            ratio = fk_s / run["seconds"]
            print(f"kinematics: FK {fk_s * 1e3:.0f} ms for {rows} frames at 30 fps (2 arms "
                  f"measured + commanded, 2 wrist cameras) / conversion {run['seconds']:.1f} s "
                  f"({frames} frame pairs, {run['grid_frames']:.0f} grid frames) = {ratio:.2%} "
                  "(target <= 2 %)")  # fmt: skip
            return
        best = imported_row(raw, work, args.max_gap_ms, args.repeats)
        native, imported = frames / best["native"], frames / best["imported"]
        print(f"imported upstream episode: {imported:.1f} pairs/s, the same recording native "
              f"{native:.1f} pairs/s; imported / native {imported / native:.3f} (target >= 0.90;"
              f" best of {args.repeats} each, alternating)")  # fmt: skip
        if args.only_imported:
            return
        runs = {
            mode: end_to_end(raw, work / f"processed-{mode}" / "0000", args.max_gap_ms, mode)
            for mode in VARIANTS
        }
        sync = sync_figures(raw, work / "processed-kept" / "0000")
        pairs = load_sample(raw, args.sample)
        ceiling_pairs_per_s = ceiling(pairs, rounds=2)
        fair_pairs_per_s = decode_encode_ceiling(_payloads(raw, args.sample), rounds=2)
        upstream_s = upstream(raw, work / "upstream", args.sample)
        table = png_table(pairs)
    print(
        f"episode: {frames} frame pairs (colour + depth) from {len(CAMERAS)} cameras, "
        f"PNG params {png_params()}"
    )
    print(
        f"ceilings ({os.cpu_count()} threads): encode only {ceiling_pairs_per_s:.1f} pairs/s, "
        f"decode + encode {fair_pairs_per_s:.1f} pairs/s; upstream strategy "
        f"{upstream_s * 1e3:.1f} ms per pair = {1 / upstream_s:.1f} pairs/s"
    )
    for mode, what in VARIANTS.items():
        run = runs[mode]
        rate = frames / run["seconds"]
        print(
            f"end to end, {what}: {run['seconds']:.1f} s, {rate:.1f} pairs/s; "
            f"/ encode ceiling {rate / ceiling_pairs_per_s:.2f} (target >= 0.80), "
            f"/ decode+encode {rate / fair_pairs_per_s:.2f}, "
            f"x upstream {rate * upstream_s:.2f} (target >= 3)"
        )
    print(
        f"peak RSS of the conversion process: {max(r['peak_rss_mb'] for r in runs.values()):.0f}"
        f" MB (target <= 1.5 GB), {runs['kept']['grid_frames']} grid frames"
    )
    print(
        f"sync: cam-to-cam |error| p99 {sync['sync_p99_ms']:.2f} ms, max {sync['sync_max_ms']:.2f}"
        f" ms (targets 5 ms, half a period); timestamps vs true capture p99 "
        f"{sync['stamp_p99_ms']:.2f} ms, max {sync['stamp_max_ms']:.2f} ms "
        f"({sync['stamp_samples']:.0f} frames); {sync['dropped_slots']:.0f} grid slots dropped"
    )
    print("PNG parameters (one thread, ms and KB per image):")
    for row in table:
        print(
            "  level {level} {strategy:8s} {filter:9s} colour {color_ms:5.1f} ms {color_kb:5.0f} KB"
            "   depth {depth_ms:5.1f} ms {depth_kb:5.0f} KB".format(**row)
        )


if __name__ == "__main__":
    main()
