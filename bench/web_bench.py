"""The review console's server time over many episodes, SQLite vs PostgreSQL.

Seeds a fresh database per backend as `status_bench.py` does (100,000 episodes by default),
points 500 of them at one processed episode of 900 frames on disk (lowdim.npz, metadata and
a 640x480 depth frame per camera; the pictures themselves are separate requests and not
timed), then times requests through the ASGI app in this process (Starlette's TestClient:
routing, queries, templates, no network):
- list_default: /episodes (newest 50, the count, the per-task summary);
- list_filtered: one task's successful, unreviewed episodes;
- list_failed_check: episodes whose latest validation failed `check_3`;
- list_sorted_page: sorted by frames, page 20;
- episode_page: one processed episode's page (plots, checks, runs, history, neighbours), a
  different episode each time (its first view: the depth scales are computed);
- episode_page_again: the same episode's page again (the depth scales kept).
And, alone, the SVG of a 900-frame episode's 14 joint plots (target <= 200 ms).

`--index-ab` times the sorted lists (by frames, by duration, page 20) side by side without
and with migration 0005's indexes, in alternating rounds on the same database.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy import text, update

sys.path.insert(0, str(Path(__file__).resolve().parent))
from status_bench import bench_parser, fill, prepare

from raiden_platform.db import migrate
from raiden_platform.db.engine import make_engine, make_session_factory
from raiden_platform.db.models import Episode
from raiden_platform.storage import LocalObjectStore
from raiden_platform.web import plots
from raiden_platform.web.app import create_app
from raiden_platform.web.config import WebConfig
from raiden_platform.web.processed import ProcessedFiles

TARGETS_MS = {"list": 150.0, "episode_page": 250.0, "plots": 200.0}
FRAMES = 900
CAMERAS = ("left", "right", "scene")
PROCESSED = "processed/bench/0000"


def write_processed(data_dir: Path) -> None:
    root = data_dir / PROCESSED
    grid = 1_770_000_000_000_000_000 + np.arange(FRAMES, dtype=np.int64) * 33_333_333
    phase = np.linspace(0, 6, FRAMES)[:, None]
    joints = np.sin(phase + np.arange(14)).astype(np.float32)
    arrays: dict[str, Any] = {"timestamps": grid, "joints": joints, "joints_cmd": joints + 0.01}
    rng = np.random.default_rng(1)
    for camera in CAMERAS:
        arrays[f"sync_error_ns_{camera}"] = rng.integers(-2_000_000, 2_000_000, FRAMES)
        depth_dir = root / "depth" / camera
        depth_dir.mkdir(parents=True)
        depth = rng.integers(400, 2000, (480, 640)).astype(np.uint16)
        cv2.imwrite(str(depth_dir / f"{FRAMES // 2:06d}.png"), depth)
    np.savez(root / "lowdim.npz", **arrays)
    (root / "metadata.json").write_text(
        json.dumps({"cameras": list(CAMERAS), "frame_count": FRAMES})
    )
    (root / "manifest.json").write_text("{}")


def point_episodes_at_it(engine: Any, count: int, seed: int = 3) -> list[str]:
    with engine.begin() as conn:
        ids = [row[0] for row in conn.execute(text("SELECT id FROM episodes"))]
        chosen = random.Random(seed).sample(ids, count)
        conn.execute(
            update(Episode)
            .where(Episode.id.in_(chosen))
            .values(processed_path=PROCESSED, processed_frame_count=FRAMES, cameras=list(CAMERAS))
        )
    return [str(i) for i in chosen]


def _store(data_dir: Path) -> Callable[[], LocalObjectStore]:
    return lambda: LocalObjectStore(data_dir / "store")


def timed(fn: Callable[[], object], iterations: int, warmup: int = 5) -> dict[str, float]:
    """Wall-clock percentiles, and the median CPU time of this process per call: on a shared,
    loaded machine the CPU time says what a request costs when the cores are free (for
    PostgreSQL it leaves out the server's own work)."""
    for _ in range(warmup):
        fn()
    samples, cpu = [], []
    for _ in range(iterations):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        samples.append((time.perf_counter() - start) * 1000)
        cpu.append((time.process_time() - start_cpu) * 1000)
    samples.sort()
    pick = lambda q: samples[min(len(samples) - 1, int(len(samples) * q))]  # noqa: E731
    return {"p50_ms": statistics.median(samples), "p95_ms": pick(0.95), "p99_ms": pick(0.99),
            "cpu_p50_ms": statistics.median(cpu)}  # fmt: skip


def get(client: Any, url: str) -> Callable[[], None]:
    def run() -> None:
        response = client.get(url)
        assert response.status_code == 200, (url, response.status_code, response.text[:300])

    return run


def cases(client: Any, episode_ids: list[str]) -> dict[str, Callable[[], None]]:
    pages = iter(episode_ids * 1000)
    episode = lambda: get(client, f"/episodes/{next(pages)}")()  # noqa: E731
    return {
        "list_default": get(client, "/episodes"),
        "list_filtered": get(client, "/episodes?task=task_07&verdict=success&reviewed=no"),
        "list_failed_check": get(client, "/episodes?check=check_3"),
        "list_sorted_page": get(client, "/episodes?sort=frames&page=20"),
        "episode_page": episode,
        "episode_page_again": get(client, f"/episodes/{episode_ids[0]}"),
    }


# Migration 0005's indexes, as its upgrade creates them.
SORT_INDEXES = {
    "ix_episodes_sort_frames": "coalesce(processed_frame_count, -1)",
    "ix_episodes_sort_duration": "coalesce(duration_s, -1.0)",
}
AB_URLS = {"sorted_frames": "/episodes?sort=frames&page=20",
           "sorted_duration": "/episodes?sort=duration&page=20"}  # fmt: skip


def set_sort_indexes(engine: Any, present: bool) -> None:
    analyze = "ANALYZE episodes"
    with engine.begin() as conn:
        for name, expression in SORT_INDEXES.items():
            conn.execute(text(f"DROP INDEX IF EXISTS {name}"))
            if present:
                conn.execute(text(f"CREATE INDEX {name} ON episodes ({expression}, id)"))
        conn.execute(text(analyze))


def index_ab(client: Any, engine: Any, iterations: int, rounds: int = 5) -> dict[str, Any]:
    """p50/p95 of each sorted list without and with the indexes, measured in `rounds`
    alternating blocks so a change in the machine's load falls on both."""
    samples: dict[str, dict[str, list[float]]] = {
        state: {case: [] for case in AB_URLS} for state in ("without", "with")
    }
    cpu: dict[str, dict[str, list[float]]] = {
        state: {case: [] for case in AB_URLS} for state in ("without", "with")
    }
    per_round = max(1, iterations // rounds)
    for _ in range(rounds):
        for state in ("without", "with"):
            set_sort_indexes(engine, state == "with")
            for case, url in AB_URLS.items():
                run = get(client, url)
                for _ in range(3):
                    run()  # warm-up after the change
                for _ in range(per_round):
                    start, start_cpu = time.perf_counter(), time.process_time()
                    run()
                    samples[state][case].append((time.perf_counter() - start) * 1000)
                    cpu[state][case].append((time.process_time() - start_cpu) * 1000)
    set_sort_indexes(engine, True)

    def summary(values: list[float], cpu_ms: list[float]) -> dict[str, float]:
        values = sorted(values)
        return {"p50_ms": statistics.median(values),
                "p95_ms": values[min(len(values) - 1, int(len(values) * 0.95))],
                "cpu_p50_ms": statistics.median(cpu_ms)}  # fmt: skip

    return {state: {case: summary(v, cpu[state][case]) for case, v in by_case.items()}
            for state, by_case in samples.items()}  # fmt: skip


def plot_time(iterations: int) -> dict[str, float]:
    grid = np.arange(FRAMES, dtype=np.int64) * 33_333_333
    joints = np.sin(np.linspace(0, 6, FRAMES)[:, None] + np.arange(14))
    return timed(lambda: plots.joint_panels(grid, joints, joints + 0.01), iterations)


def main() -> None:
    import warnings

    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from starlette.testclient import TestClient

    parser = bench_parser(__doc__)
    parser.add_argument(
        "--index-ab",
        action="store_true",
        help="only the sorted lists, without and with migration 0005's indexes",
    )
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"plots_900_frames": plot_time(args.iterations)}
    for backend in args.backends.split(","):
        url, cleanup = prepare(backend, args.workdir)
        try:
            engine = make_engine(url)
            migrate.upgrade(engine)
            fill(engine, args.episodes)
            with tempfile.TemporaryDirectory() as scratch:
                data_dir = Path(scratch) / "data"
                write_processed(data_dir)
                episode_ids = point_episodes_at_it(engine, 500)
                files = ProcessedFiles(data_dir, _store(data_dir), Path(scratch) / "cache")
                config = WebConfig(sessions=make_session_factory(engine), files=files,
                                   reviewer="bench")  # fmt: skip
                with TestClient(create_app(config), base_url="http://127.0.0.1:8765") as client:
                    if args.index_ab:
                        results[backend] = index_ab(client, engine, args.iterations)
                    else:
                        runs = cases(client, episode_ids)
                        results[backend] = {n: timed(fn, args.iterations)
                                            for n, fn in runs.items()}  # fmt: skip
            engine.dispose()
        finally:
            cleanup()
    out = args.workdir / ("web_bench_index_ab.json" if args.index_ab else "web_bench.json")
    out.write_text(json.dumps({"episodes": args.episodes, "results": results}, indent=2))
    (report_ab if args.index_ab else report)(results, args)


def report_ab(results: dict[str, Any], args: argparse.Namespace) -> None:
    print(f"\n{args.episodes} episodes, {args.iterations} iterations a case and state (ms)\n")
    print("| backend | case | without p50 / p95 (CPU p50) | with p50 / p95 (CPU p50) "
          "| with / without: p95, CPU |")  # fmt: skip
    print("|---|---|---|---|---|")
    for backend, by_state in results.items():
        if backend == "plots_900_frames":
            continue
        for case in AB_URLS:
            off, on = by_state["without"][case], by_state["with"][case]
            cells = [f"{r['p50_ms']:.1f} / {r['p95_ms']:.1f} ({r['cpu_p50_ms']:.1f})"
                     for r in (off, on)]  # fmt: skip
            print(f"| {backend} | {case} | {cells[0]} | {cells[1]} | "
                  f"{on['p95_ms'] / off['p95_ms']:.2f}, "
                  f"{on['cpu_p50_ms'] / off['cpu_p50_ms']:.2f} |")  # fmt: skip


def report(results: dict[str, Any], args: argparse.Namespace) -> None:
    backends = [b for b in results if b != "plots_900_frames"]
    print(f"\n{args.episodes} episodes, {args.iterations} iterations (ms)\n")
    print("| case | " + " | ".join(f"{b} p50 / p95 (CPU p50)" for b in backends)
          + " | worst p95 / target |")  # fmt: skip
    print("|---|" + "---|" * len(backends) + "---|")
    for case in next(iter(results[b] for b in backends)):
        target = TARGETS_MS["episode_page" if case.startswith("episode") else "list"]
        cells = [
            f"{r['p50_ms']:.1f} / {r['p95_ms']:.1f} ({r['cpu_p50_ms']:.1f})"
            for r in (results[b][case] for b in backends)
        ]
        worst = max(results[b][case]["p95_ms"] for b in backends)
        print(f"| {case} | " + " | ".join(cells) + f" | {worst / target:.2f} |")
    plot = results["plots_900_frames"]
    print(f"\n14 joint plots of {FRAMES} frames: p50 {plot['p50_ms']:.1f} ms, p95 "
          f"{plot['p95_ms']:.1f} ms, CPU p50 {plot['cpu_p50_ms']:.1f} ms "
          f"(target {TARGETS_MS['plots']:.0f} ms)")  # fmt: skip


if __name__ == "__main__":
    main()
