"""Processing-flow benchmark: what Prefect orchestration costs on top of the work, and what the
upload path costs against plain boto3.

Records one episode on the simulated rig (three 640x480 cameras at 30 fps, --duration s; with
sensor noise, as the conversion bench, so frames cost what a real camera's cost), then, side
by side in one process and alternating (these machines are noisy):

1. pure: `convert_episode` + `validate_episode` + `upload_tree` (local store), plain calls;
2. flow: `process_episode(reconvert=True)` against a Prefect API started once beforehand
   (a temporary one, or $PREFECT_API_URL), with its stage times from `processing_runs`;
   targets: the flow's convert+align stages within 15 % of pure conversion, and the whole
   flow within 15 % of conversion on top of the pure pipeline;
   also, inside each flow run, the time spent in the library's own work (prepare, each
   camera's extraction, finish, validation, upload_tree; overlapping calls counted once) is
   clocked, so the rest, the flow's own cost, is measured apart from disk and CPU noise in
   the work itself;
3. upload: the processed episode to a moto S3 server (its own process, on loopback) with
   `upload_tree(S3ObjectStore)` (checksums, verification, manifest last) against a plain
   `boto3 upload_file` loop; target >= 80 % of the plain loop's throughput.

Before each timed run, the earlier run's output is removed and everything dirty written
back; both local object stores are on tmpfs (`--store-on-disk` to change it), because an
fsync-bound upload to disk varies by 30 % from run to run here. The order of plain and
flow runs swaps every repeat.

    python bench/flow_bench.py --duration 30 --repeats 5 [--no-s3]
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from conversion_bench import bench_env, record  # noqa: E402  (bench/ is on sys.path)


class WorkClock:
    """Clocks the library calls the flow's tasks make (patched where the tasks look them up),
    as (start, end) intervals; `busy_s` is the length of their union."""

    def __init__(self) -> None:
        self.intervals: list[tuple[float, float]] = []
        self.by_call: dict[str, float] = {}

    def install(self) -> None:
        import flows.conversion_tasks as tasks
        import flows.upload as upload
        from raiden_platform.conversion.pipeline import ConversionJob

        for owner, name in ((tasks, "prepare"), (tasks, "validate_episode"),
                            (upload, "upload_tree"), (ConversionJob, "extract"),
                            (ConversionJob, "finish")):  # fmt: skip
            setattr(owner, name, self._clocked(name, getattr(owner, name)))

    def clear(self) -> None:
        self.intervals.clear()
        self.by_call.clear()

    def _clocked(self, name: str, call: Any) -> Any:
        def clocked(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                ended = time.perf_counter()
                self.intervals.append((started, ended))
                self.by_call[name] = self.by_call.get(name, 0.0) + ended - started

        return clocked

    def busy_s(self) -> float:
        total, reach = 0.0, float("-inf")
        for start, end in sorted(self.intervals):
            if end > reach:
                total += end - max(start, reach)
                reach = end
        return total


def children_cpu_s() -> float:
    """CPU seconds used so far by this process's child processes (the temporary Prefect
    server), from /proc."""
    from rig_bench import proc_cpu_s

    children: list[str] = []
    for task_dir in Path("/proc/self/task").iterdir():
        try:
            children += (task_dir / "children").read_text().split()
        except OSError:
            continue  # a thread that has just ended
    return sum(proc_cpu_s(Path(f"/proc/{pid}/stat")) for pid in children)


def settle() -> None:
    """Write back what earlier runs (and their clean-up) left dirty, so it does not land in
    the next timed run."""
    os.sync()
    time.sleep(1.0)


def empty_store(store_dir: Path) -> None:
    """Empty a store dir, or the tmpfs dir it links to."""
    if store_dir.is_symlink():
        target = store_dir.resolve()
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir()
    else:
        shutil.rmtree(store_dir, ignore_errors=True)


def stores_in_memory(work: Path) -> None:
    """Both local object stores (plain and flow) on tmpfs: the upload to a disk store is
    fsync-bound, and on these VMs its time varies by 30 % from run to run, either way, which
    would drown what the flow adds. The conversion's own output stays on disk."""
    shm = Path(tempfile.mkdtemp(prefix="flow-bench-stores-", dir="/dev/shm"))
    atexit.register(shutil.rmtree, shm, ignore_errors=True)
    for link in (work / "pure-store", work / "data" / "object-store"):
        if link.is_symlink():
            link.unlink()
        shutil.rmtree(link, ignore_errors=True)
        target = shm / link.name
        target.mkdir()
        link.symlink_to(target)


def usable(work: Path) -> bool:
    """Converts once (which also warms the caches): False if the recording has a joint gap
    the converter rejects."""
    from raiden_platform.errors import EpisodeDataError

    (raw_dir,) = (work / "data" / "raw" / "bench").iterdir()
    try:
        pure_run(raw_dir, work)
    except EpisodeDataError as exc:
        print(f"re-recording: {exc}", file=sys.stderr)
        return False
    return True


def pure_run(raw_dir: Path, work: Path, clock: WorkClock | None = None) -> dict[str, float]:
    from flows.upload import manifest_files
    from raiden_platform.conversion.pipeline import convert_episode
    from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
    from raiden_platform.storage import LocalObjectStore, TreeFile, upload_tree

    out = work / "pure" / "0000"
    shutil.rmtree(work / "pure", ignore_errors=True)
    store_dir = work / "pure-store"
    empty_store(store_dir)
    settle()
    if clock is not None:
        clock.clear()
    started = time.perf_counter()
    result = convert_episode(raw_dir, out, force=True)
    converted = time.perf_counter()
    report = validate_episode(raw_dir, out, ValidationThresholds())
    validated = time.perf_counter()
    store = LocalObjectStore(store_dir)
    for area, root in (("raw", raw_dir), ("processed", out)):
        files = [TreeFile(f.relative_path, f.sha256, f.size_bytes) for f in manifest_files(root)]
        upload_tree(store, root, f"bench/{area}", files)
    uploaded = time.perf_counter()
    empty_store(store_dir)  # 3.6 GB in memory: gone before the next run
    assert report.passed, report.summary()
    calls = {} if clock is None else {f"in_{k}": v for k, v in clock.by_call.items()}
    return {"convert": converted - started, "validate": validated - converted,
            "upload": uploaded - validated, "total": uploaded - started,
            "frames": float(result.frames), **calls}  # fmt: skip


def flow_run(
    episode_id: uuid.UUID, data_dir: Path, sessions: Any, clock: WorkClock
) -> dict[str, float]:
    from flows.process_episode import process_episode
    from raiden_platform.db import runs
    from raiden_platform.db.engine import session_scope

    # As for the plain calls: no earlier output to replace (deleting 1.9 GB would be timed,
    # and its write-back would slow the upload), an empty store.
    shutil.rmtree(data_dir / "processed", ignore_errors=True)
    empty_store(data_dir / "object-store")
    settle()
    clock.clear()
    server_cpu = children_cpu_s()
    started = time.perf_counter()
    result = process_episode(str(episode_id), reconvert=True)
    total = time.perf_counter() - started
    work_s = clock.busy_s()
    server_cpu = children_cpu_s() - server_cpu
    empty_store(data_dir / "object-store")  # 3.6 GB in memory: gone before the next run
    assert result["outcome"] == "uploaded", result
    with session_scope(sessions) as session:
        stages = runs.runs_of(session, episode_id)[-4:]
        seconds = {r.stage: (r.finished_at - r.started_at).total_seconds() for r in stages}
    calls = {f"in_{name}": seconds for name, seconds in clock.by_call.items()}
    return {**seconds, "total": total, "work": work_s, "own": total - work_s,
            "server_cpu": server_cpu, **calls}  # fmt: skip


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def upload_bench(tree: Path, repeats: int) -> dict[str, Any]:
    """Plain boto3 upload_file loop vs upload_tree(S3ObjectStore), on a moto server."""
    from boto3.s3.transfer import TransferConfig

    from flows.upload import manifest_files
    from raiden_platform.storage import TreeFile, upload_tree
    from raiden_platform.storage.s3 import S3ObjectStore, make_s3_client

    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.environ.setdefault("AWS_ACCESS_KEY_ID", "bench")
    os.environ.setdefault("AWS_SECRET_ACCESS_KEY", "bench")
    try:
        endpoint = f"http://127.0.0.1:{port}"
        client = make_s3_client(endpoint, "us-east-1")
        for _ in range(100):
            try:
                client.list_buckets()
                break
            except Exception:
                time.sleep(0.1)
        files = [TreeFile(f.relative_path, f.sha256, f.size_bytes) for f in manifest_files(tree)]
        total_bytes = sum(f.size_bytes for f in files) + (tree / "manifest.json").stat().st_size
        plain_config = TransferConfig(multipart_threshold=8 << 20, multipart_chunksize=8 << 20)
        plain, ours = [], []
        for i in range(repeats):
            bucket = f"bench-{i}-{uuid.uuid4().hex[:8]}"
            client.create_bucket(Bucket=bucket)
            started = time.perf_counter()
            for f in [*files, TreeFile("manifest.json", "", 0)]:
                client.upload_file(
                    str(tree / f.relative_path),
                    bucket,
                    f"plain/{f.relative_path}",
                    Config=plain_config,
                )
            plain.append(total_bytes / (time.perf_counter() - started) / 1e6)
            store = S3ObjectStore(client, bucket)
            started = time.perf_counter()
            upload_tree(store, tree, "ours", files)
            ours.append(total_bytes / (time.perf_counter() - started) / 1e6)
        return {
            "files": len(files) + 1,
            "megabytes": round(total_bytes / 1e6, 1),
            "plain_mb_s": [round(v, 1) for v in plain],
            "ours_mb_s": [round(v, 1) for v in ours],
            "ratio": round(statistics.median(ours) / statistics.median(plain), 3),
        }
    finally:
        server.terminate()
        server.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--work", type=Path, default=None, help="keep files under this dir")
    parser.add_argument("--clean", action="store_true", help="record without sensor noise")
    parser.add_argument("--no-s3", action="store_true", help="skip the upload benchmark (3.)")
    parser.add_argument(
        "--store-on-disk", action="store_true", help="local object stores on disk, not tmpfs"
    )
    args = parser.parse_args()
    for _attempt in range(3):  # a loaded machine can stall the recorder past the gap limit
        work = Path(tempfile.mkdtemp(prefix="flow-bench-", dir=args.work))
        if args.work is None:  # a few GB of recordings and outputs: gone when the bench ends
            atexit.register(shutil.rmtree, work, ignore_errors=True)
        record(work, args.duration, noisy=not args.clean)
        env = bench_env(work)
        if usable(work):
            break
    else:
        raise SystemExit("three recordings in a row had robot-data gaps; is the machine busy?")
    if not args.store_on_disk and Path("/dev/shm").is_dir():
        stores_in_memory(work)
    for name in ("RAIDEN_DATA_DIR", "RAIDEN_DATABASE_URL"):
        os.environ[name] = env[name]
    os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

    from prefect import flow

    from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
    from raiden_platform.db.models import Episode

    @flow(persist_result=False)
    def warm_up() -> None:  # starts the temporary API (when there is no PREFECT_API_URL)
        return None

    started = time.perf_counter()
    warm_up()
    api_start = time.perf_counter() - started
    sessions = make_session_factory(make_engine(env["RAIDEN_DATABASE_URL"]))
    with session_scope(sessions) as session:
        episode = session.query(Episode).one()
        episode_id, raw_dir = episode.id, work / "data" / episode.raw_path
    data_dir = work / "data"
    clock = WorkClock()
    clock.install()
    flow_run(episode_id, data_dir, sessions, clock)  # first run: imports, caches, limits
    pure, flowed = [], []
    for repeat in range(args.repeats):  # the order alternates, so neither always goes first
        if repeat % 2:
            flowed.append(flow_run(episode_id, data_dir, sessions, clock))
        pure.append(pure_run(raw_dir, work, clock))
        if not repeat % 2:
            flowed.append(flow_run(episode_id, data_dir, sessions, clock))

    def median(rows: list[dict[str, float]], key: str) -> float:
        return statistics.median(row[key] for row in rows)

    conversion = median(pure, "convert")
    flow_conversion = statistics.median(r["convert"] + r["align"] for r in flowed)
    pure_total = median(pure, "total")
    stages = ("convert", "validate", "upload", "total")
    report = {
        "episode_s": args.duration, "frames": median(pure, "frames"),
        "api_start_s": round(api_start, 2),
        "pure_s": {k: round(median(pure, k), 2) for k in stages},
        "flow_s": {k: round(median(flowed, k), 2)
                   for k in ("convert", "align", "validate", "upload", "total", "work", "own")},
        "conversion_overhead": round((flow_conversion - conversion) / conversion, 3),
        "flow_overhead_vs_conversion": round(
            (median(flowed, "total") - pure_total) / conversion, 3),
        "flow_own_vs_conversion": round(median(flowed, "own") / conversion, 3),
        "runs": {"pure": pure, "flow": flowed},
    }  # fmt: skip
    if not args.no_s3:
        report["upload"] = upload_bench(data_dir / "processed" / "bench" / "0000", args.repeats)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
