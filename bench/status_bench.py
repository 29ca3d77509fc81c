"""`raiden status` and the `episode_status` view over many episodes, SQLite vs PostgreSQL.

Fills a fresh database per backend with N episodes (20 tasks, 12 teachers, mixed verdicts and
states, validation checks on the processed ones), then times, in this process:
- status_default: what `raiden status` does with no options (newest 20 rows, the total,
  the per-task summary) including rendering the Rich tables;
- view_newest: SELECT * FROM episode_status ORDER BY created_at DESC LIMIT 20;
- view_filtered: one task's successful episodes, newest 50;
- view_failed_count: SELECT count(*) FROM episode_status WHERE processing_state = 'failed'.
Also reports the wall time of the whole `raiden status` process a few times (Python start-up
and imports included), for information.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import statistics
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from rich.console import Console
from sqlalchemy import insert, text
from sqlalchemy.engine import Engine, make_url

from raiden_platform.cli import output
from raiden_platform.cli.state import CliState
from raiden_platform.cli.status_commands import status_command
from raiden_platform.db import migrate
from raiden_platform.db.engine import make_engine
from raiden_platform.db.models import Episode, ProcessingRun, Rig, Task, Teacher, ValidationCheck

TARGET_P50_MS = 50.0
PG_ADMIN = os.environ.get(
    "RAIDEN_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


def fill(engine: Engine, n: int, seed: int = 7) -> None:
    rng = random.Random(seed)
    t0 = datetime(2026, 1, 1, tzinfo=UTC)
    with engine.begin() as conn:
        conn.execute(insert(Rig), [{"name": f"rig-{i}", "created_at": t0} for i in range(2)])
        conn.execute(
            insert(Teacher), [{"name": f"teacher-{i}", "created_at": t0} for i in range(12)]
        )
        conn.execute(
            insert(Task),
            [
                {"name": f"task_{i:02d}", "instruction": f"do thing {i}", "created_at": t0}
                for i in range(20)
            ],
        )
    next_index: dict[int, int] = {}
    episodes: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    checks: list[dict[str, Any]] = []
    for k in range(n):
        task_id = rng.randint(1, 20)
        index = next_index.get(task_id, 0)
        next_index[task_id] = index + 1
        started = t0 + timedelta(seconds=40 * k)
        processing = rng.choices(
            ["none", "queued", "converting", "validated", "uploaded", "failed"],
            weights=[30, 2, 1, 2, 60, 5],
        )[0]
        episode_id = uuid.uuid4()
        episodes.append(
            {
                "id": episode_id,
                "task_id": task_id,
                "teacher_id": rng.randint(1, 12),
                "rig_id": rng.randint(1, 2),
                "episode_index": index,
                "raw_path": f"raw/task_{task_id:02d}/{index:04d}",
                "started_at": started,
                "ended_at": started + timedelta(seconds=30),
                "duration_s": 30.0,
                "robot_frame_count": 3000,
                "robot_hz": 100.0,
                "cameras": ["left", "right", "scene"],
                "recording_state": rng.choices(["recorded", "incomplete"], weights=[97, 3])[0],
                "verdict": rng.choices(["success", "failure", "pending"], weights=[80, 15, 5])[0],
                "processing_state": processing,
                "attempt_count": 1,
                "processed_frame_count": 900 if processing in ("validated", "uploaded") else None,
                "s3_uri": f"s3://bucket/raiden/{episode_id}" if processing == "uploaded" else None,
                "created_at": started,
                "updated_at": started,
            }
        )
        if processing in ("validated", "uploaded", "failed"):
            run_id = len(runs) + 1
            runs.append(
                {
                    "id": run_id,
                    "episode_id": episode_id,
                    "stage": "validate",
                    "started_at": started,
                    "outcome": "succeeded",
                    "parameters": {},
                }
            )
            for c in range(5):
                checks.append(
                    {
                        "episode_id": episode_id,
                        "processing_run_id": run_id,
                        "name": f"check_{c}",
                        "passed": rng.random() > 0.03,
                        "severity": "error",
                        "message": "",
                    }
                )
    with engine.begin() as conn:
        for rows, model in ((episodes, Episode), (runs, ProcessingRun), (checks, ValidationCheck)):
            for start in range(0, len(rows), 5000):
                conn.execute(insert(model), rows[start : start + 5000])
    # Statistics and (on PostgreSQL) the visibility map that index-only scans need, as
    # autovacuum keeps them on a live database.
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("VACUUM ANALYZE" if engine.dialect.name == "postgresql" else "ANALYZE"))


def timed(fn: Callable[[], object], iterations: int, warmup: int = 5) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(iterations):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1000)
    samples.sort()
    return {
        "p50_ms": statistics.median(samples),
        "p99_ms": samples[min(len(samples) - 1, int(len(samples) * 0.99))],
        "max_ms": samples[-1],
    }


def status_default(url: str) -> Callable[[], None]:
    """`raiden status` without options, in-process, rendering into a throwaway console."""
    os.environ["RAIDEN_DATABASE_URL"] = url
    state = CliState()

    class Ctx:
        obj = state

    # One console per process, as in the CLI; its buffer is emptied between runs.
    buffer = io.StringIO()
    output.stdout = Console(file=buffer, width=160)

    def run() -> None:
        buffer.seek(0)
        buffer.truncate()
        status_command(
            Ctx(), task=None, verdict=None, state=None, limit=20, show_all=False, as_json=False
        )  # type: ignore[arg-type]

    return run


def view_query(engine: Engine, sql: str) -> Callable[[], None]:
    def run() -> None:
        with engine.connect() as conn:
            conn.execute(text(sql)).fetchall()

    return run


VIEW_QUERIES = {
    "view_newest": "SELECT * FROM episode_status ORDER BY created_at DESC LIMIT 20",
    "view_filtered": "SELECT * FROM episode_status WHERE task = 'task_07' AND verdict = 'success' "
    "ORDER BY created_at DESC LIMIT 50",
    "view_failed_count": "SELECT count(*) FROM episode_status WHERE processing_state = 'failed'",
}


def cli_wall_times(url: str, runs: int = 3) -> list[float]:
    env = {**os.environ, "RAIDEN_DATABASE_URL": url, "COLUMNS": "160"}
    raiden = Path(sys.executable).with_name("raiden")
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run([str(raiden), "status"], env=env, check=True, capture_output=True)
        times.append((time.perf_counter() - start) * 1000)
    return times


def prepare(backend: str, workdir: Path) -> tuple[str, Callable[[], None]]:
    if backend == "sqlite":
        path = workdir / "bench.db"
        path.unlink(missing_ok=True)
        return f"sqlite:///{path}", lambda: None
    admin = make_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    name = f"raiden_bench_{uuid.uuid4().hex[:8]}"
    with admin.connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}"))

    def drop() -> None:
        with admin.connect() as conn:
            conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        admin.dispose()

    return make_url(PG_ADMIN).set(database=name).render_as_string(False), drop


def bench_parser(doc: str) -> argparse.ArgumentParser:
    """The options this bench and web_bench.py share, described by the first line of `doc`:
    how many episodes to seed, timed iterations, which backends, where results go."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100_000)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--backends", default="sqlite,postgresql")
    parser.add_argument("--workdir", type=Path, default=Path("bench/results"))
    return parser


def main() -> None:
    args = bench_parser(__doc__).parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for backend in args.backends.split(","):
        url, cleanup = prepare(backend, args.workdir)
        try:
            engine = make_engine(url)
            migrate.upgrade(engine)
            start = time.perf_counter()
            fill(engine, args.episodes)
            fill_s = time.perf_counter() - start
            cases = {"status_default": status_default(url)}
            cases.update({name: view_query(engine, sql) for name, sql in VIEW_QUERIES.items()})
            results[backend] = {name: timed(fn, args.iterations) for name, fn in cases.items()}
            results[backend]["cli_wall_ms"] = {"runs": cli_wall_times(url)}
            results[backend]["fill_s"] = {"seconds": fill_s}
            engine.dispose()
        finally:
            cleanup()
    out = args.workdir / "status_bench.json"
    out.write_text(json.dumps({"episodes": args.episodes, "results": results}, indent=2))
    print(
        f"\n{args.episodes} episodes, {args.iterations} iterations;"
        f" target p50 <= {TARGET_P50_MS} ms\n"
    )
    backends = list(results)
    print("| case | " + " | ".join(f"{b} p50 / p99 (ms)" for b in backends) + " | p50 / target |")
    print("|---|" + "---|" * len(backends) + "---|")
    for case in ("status_default", *VIEW_QUERIES):
        cells = [
            f"{results[b][case]['p50_ms']:.1f} / {results[b][case]['p99_ms']:.1f}" for b in backends
        ]
        worst = max(results[b][case]["p50_ms"] for b in backends)
        print(f"| {case} | " + " | ".join(cells) + f" | {worst / TARGET_P50_MS:.2f} |")
    for b in backends:
        walls = ", ".join(f"{t:.0f}" for t in results[b]["cli_wall_ms"]["runs"])
        print(
            f"\n{b}: whole `raiden status` process {walls} ms;"
            f" fill {results[b]['fill_s']['seconds']:.1f} s"
        )


if __name__ == "__main__":
    main()
