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
3. upload: the processed episode to a moto S3 server (its own process, on loopback) with
   `upload_tree(S3ObjectStore)` (checksums, verification, manifest last) against a plain
   `boto3 upload_file` loop; target >= 80 % of the plain loop's throughput.

    python bench/flow_bench.py --duration 30 --repeats 2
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


def pure_run(raw_dir: Path, work: Path) -> dict[str, float]:
    from flows.upload import manifest_files
    from raiden_platform.conversion.pipeline import convert_episode
    from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
    from raiden_platform.storage import LocalObjectStore, TreeFile, upload_tree

    out = work / "pure" / "0000"
    shutil.rmtree(work / "pure", ignore_errors=True)
    store_dir = work / "pure-store"
    shutil.rmtree(store_dir, ignore_errors=True)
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
    assert report.passed, report.summary()
    return {"convert": converted - started, "validate": validated - converted,
            "upload": uploaded - validated, "total": uploaded - started,
            "frames": float(result.frames)}  # fmt: skip


def flow_run(episode_id: uuid.UUID, data_dir: Path, sessions: Any) -> dict[str, float]:
    from flows.process_episode import process_episode
    from raiden_platform.db import runs
    from raiden_platform.db.engine import session_scope

    shutil.rmtree(data_dir / "object-store", ignore_errors=True)
    started = time.perf_counter()
    result = process_episode(str(episode_id), reconvert=True)
    total = time.perf_counter() - started
    assert result["outcome"] == "uploaded", result
    with session_scope(sessions) as session:
        stages = runs.runs_of(session, episode_id)[-4:]
        seconds = {r.stage: (r.finished_at - r.started_at).total_seconds() for r in stages}
    return {**seconds, "total": total}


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
    flow_run(episode_id, data_dir, sessions)  # first run: imports, caches, limits
    pure, flowed = [], []
    for _ in range(args.repeats):
        pure.append(pure_run(raw_dir, work))
        flowed.append(flow_run(episode_id, data_dir, sessions))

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
                   for k in ("convert", "align", "validate", "upload", "total")},
        "conversion_overhead": round((flow_conversion - conversion) / conversion, 3),
        "flow_overhead_vs_conversion": round(
            (median(flowed, "total") - pure_total) / conversion, 3),
        "runs": {"pure": pure, "flow": flowed},
    }  # fmt: skip
    report["upload"] = upload_bench(data_dir / "processed" / "bench" / "0000", args.repeats)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
