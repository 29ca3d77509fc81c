"""Dataset benchmark: the LeRobot export against PyAV alone, workers, rebuilds and appends.

Records episodes on the simulated rig (`config/rig.sim.toml`: three 640x480 cameras with depth
at 30 fps) and converts them, then, side by side in one run:

1. throughput: `export_episode` of one episode (every RGB and depth stream, PNG decoding, stats
   and parquet included) against PyAV alone encoding the same frames, already decoded in
   memory, with the same codec settings and the same one-thread-per-stream layout, every
   codec on all cores; the ratio is PyAV's time over ours;
2. workers: four episodes exported by one worker process on one core against two worker
   processes on one core each (encoder threads 1: a worker is a machine's share);
3. rebuild and append: a dataset of `--episodes` short episodes (copies of a 1 s recording
   with their own UUIDs and conversion keys) built with `raiden dataset build --local`; the
   unchanged rebuild timed as the `raiden` command a person runs; one more episode appended,
   counting what was encoded;
4. size: bytes per frame per camera in the release against the processed PNGs.

    python bench/dataset_bench.py --duration 4 --episodes 50
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.conversion_bench import _raiden  # noqa: E402
from bench.conversion_bench import bench_env as _conversion_env  # noqa: E402
from raiden_platform.datasets import features  # noqa: E402
from raiden_platform.datasets.lerobot_episode import episode_fps, export_episode  # noqa: E402
from raiden_platform.datasets.options import ExportOptions  # noqa: E402
from raiden_platform.datasets.processed import load_processed  # noqa: E402
from raiden_platform.datasets.video import StreamSettings, StreamWriter, depth_codes  # noqa: E402


def bench_env(work: Path) -> dict[str, str]:
    """The conversion bench's environment, with a joint-gap limit a loaded VM's recorder
    cannot trip (this bench measures the export, not the recording)."""
    config = work / "raiden.toml"
    if not config.exists():
        config.write_text("[validation]\nmax_robot_gap_ms = 1000.0\n")
    return {**_conversion_env(work), "RAIDEN_CONFIG_FILE": str(config)}


def record_and_convert(work: Path, task: str, duration_s: float, episodes: int = 1) -> list[Path]:
    env = bench_env(work)
    _raiden(env, "record", "--rig", str(ROOT / "config" / "rig.sim.toml"), "--task", task,
            "--teacher", "bench", "--episodes", str(episodes),
            "--duration", str(duration_s), "--verdict", "success")  # fmt: skip
    _raiden(env, "convert", "--task", task)
    return sorted((work / "data" / "processed" / task).iterdir())


def setup(work: Path) -> None:
    env = bench_env(work)
    _raiden(env, "db", "upgrade")
    for task in ("bench", "short"):
        _raiden(env, "task", "add", task, "-i", f"benchmark {task}")
    _raiden(env, "teacher", "add", "bench")


def throughput(processed: Path, work: Path, repeats: int = 2) -> dict[str, Any]:
    """Ours and PyAV alone, `repeats` pairs, the order swapped each pair (a shared VM's load
    changes by the minute): each pair's ratio and their median."""
    episode = load_processed(processed)
    options = ExportOptions()
    streams = features.video_streams(episode, options)
    frames = episode.frames * len(streams)
    # PyAV alone: the same frames decoded into memory first, then only the encoders.
    loaded = {}
    for key, camera, is_depth in streams:
        directory = processed / ("depth" if is_depth else "rgb") / camera
        images = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED if is_depth else cv2.IMREAD_COLOR)
                  for p in sorted(directory.glob("*.png"))]  # fmt: skip
        loaded[key] = [depth_codes(i, 4.095) for i in images] if is_depth else images
    sizes = {c.name: c for c in episode.cameras}
    fps = episode_fps(episode)

    def encode(stream: tuple[str, str, bool]) -> None:
        key, camera, is_depth = stream
        settings = StreamSettings.depth(options, 4.095) if is_depth else StreamSettings.rgb(options)
        writer = StreamWriter(work / f"alone-{key}.mp4", settings, fps, sizes[camera].width,
                              sizes[camera].height)  # fmt: skip
        for image in loaded[key]:
            writer.add_codes(image) if is_depth else writer.add_bgr(image)
        writer.close()

    def ours(run: int) -> float:
        started = time.perf_counter()
        # verify=False: this measures the encoding against PyAV alone; the export's own
        # verification (a decode and a compare) is not encoding and is measured elsewhere.
        export_episode(episode, work / f"part-{run}", options, f"throughput-{run}", verify=False)
        return time.perf_counter() - started

    def alone() -> float:
        started = time.perf_counter()
        with ThreadPoolExecutor(len(streams)) as pool:
            list(pool.map(encode, streams))
        return time.perf_counter() - started

    # One untimed export first: the process's one-time imports (pandas, which pyarrow loads
    # on first use) belong to a worker's start, not to an episode's export.
    ours(-1)
    pairs = []
    for run in range(repeats):
        if run % 2:
            a = alone()
            o = ours(run)
        else:
            o = ours(run)
            a = alone()
        pairs.append({"ours_s": round(o, 2), "pyav_alone_s": round(a, 2), "ratio": round(a / o, 3)})
    ratios = sorted(p["ratio"] for p in pairs)
    return {"frames": frames, "pairs": pairs, "median_ratio": ratios[len(ratios) // 2]}


_WORKER = """
import os, sys, time
from pathlib import Path
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.processed import load_processed
os.sched_setaffinity(0, {int(sys.argv[1])})
out = Path(sys.argv[2])
for i, source in enumerate(sys.argv[3:]):
    # verify=False: the scaling of the encoding over cores, not of the export's verification
    export_episode(load_processed(Path(source)), out / f"{i}", ExportOptions(encoder_threads=1),
                   f"w{i}", verify=False)
"""


def workers(processed: Path, work: Path, count: int = 4) -> dict[str, float]:
    def run(assignments: list[tuple[int, list[Path]]]) -> float:
        started = time.perf_counter()
        children = [subprocess.Popen([sys.executable, "-c", _WORKER, str(core),
                                      str(work / f"w{core}-{len(assignments)}"), *map(str, eps)])
                    for core, eps in assignments]  # fmt: skip
        if any(child.wait() for child in children):
            sys.exit("a worker failed")
        return time.perf_counter() - started

    episodes = [processed] * count
    one = run([(0, episodes)])
    two = run([(0, episodes[: count // 2]), (1, episodes[count // 2 :])])
    return {"episodes": count, "one_worker_s": one, "two_workers_s": two, "speedup": one / two}


def clone(source: Path, target: Path, work: Path) -> None:
    """A copy of a processed episode as another uploaded episode (own UUID, conversion key),
    registered in the bench database as the processing flow would leave it."""
    from raiden_platform.db import episodes, runs
    from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
    from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
    from raiden_platform.recording.episode_writer import build_manifest

    shutil.copytree(source, target)
    meta = json.loads((target / "metadata.json").read_text())
    episode_id, key = uuid.uuid4(), uuid.uuid4().hex * 2
    meta.update(episode_id=str(episode_id), conversion_key=key)
    (target / "metadata.json").write_text(json.dumps(meta))
    (target / "manifest.json").write_text(build_manifest(target, episode_id, complete=True)
                                          .model_dump_json())  # fmt: skip
    engine = make_engine(f"sqlite:///{work / 'bench.db'}")
    with session_scope(make_session_factory(engine)) as session:
        row = episodes.register_episode(session, episodes.NewEpisode(
            task="short", teacher="bench", rig="bench", episode_index=int(target.name),
            raw_path=f"raw/short/{target.name}", id=episode_id,
            recording_state=RecordingState.RECORDED, verdict=Verdict.SUCCESS))  # fmt: skip
        row.processing_state = ProcessingState.UPLOADED
        row.processed_path = f"processed/short/{target.name}"
        run_id = runs.start_run(
            session,
            episode_id,
            runs.Stage.ALIGN,
            flow_run_id=None,
            converter_version="bench",
            parameters={"conversion_key": key},
        )
        runs.finish_run(session, run_id, runs.RunOutcome.COMPLETED)
    engine.dispose()


def _timed(env: dict[str, str], *args: str) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "raiden_platform.cli", *args], env=env,
                          capture_output=True, text=True, check=True)  # fmt: skip
    return time.perf_counter() - started, done.stdout.strip().splitlines()[-1]


def rebuild_and_append(short: Path, work: Path, count: int) -> dict[str, Any]:
    env = bench_env(work)
    base = work / "data" / "processed" / "short"
    for index in range(1, count + 1):
        clone(short, base / f"{index + 1000:04d}", work)
    parts = work / "data" / "datasets" / "parts"
    out = work / "releases"
    _raiden(env, "dataset", "create", "bench", "--task", "short")
    full, _ = _timed(env, "dataset", "build", "bench", "--local", str(out))
    noop, said = _timed(env, "dataset", "build", "bench", "--local", str(out))
    before = {p.name for p in parts.iterdir()}
    clone(short, base / f"{count + 1001:04d}", work)
    append, _ = _timed(env, "dataset", "build", "bench", "--local", str(out))
    encoded = len({p.name for p in parts.iterdir()} - before)
    return {"episodes": count, "full_build_s": full, "unchanged_rebuild_s": noop,
            "unchanged_says": said, "append_one_s": append, "append_encoded": encoded}  # fmt: skip


def sizes(processed: Path, work: Path) -> list[dict[str, Any]]:
    part = work / "part-0"
    meta = json.loads((part / "part.json").read_text())
    rows = []
    for key, video in meta["videos"].items():
        camera = key.removeprefix(features.IMAGE_PREFIX).removesuffix(features.DEPTH_SUFFIX)
        kind = "depth" if key.endswith(features.DEPTH_SUFFIX) else "rgb"
        pngs = list((processed / kind / camera).glob("*.png"))
        png = sum(p.stat().st_size for p in pngs) / len(pngs)
        mp4 = (part / "videos" / f"{key}.mp4").stat().st_size / int(video["frames"])
        rows.append({"stream": key, "codec": video["info"]["video.codec"],
                     "bytes_per_frame": round(mp4), "png_bytes_per_frame": round(png),
                     "ratio": round(png / mp4, 1)})  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="the long episode, s")
    parser.add_argument("--episodes", type=int, default=50, help="episodes before the append")
    parser.add_argument("--work", type=Path, help="keep everything here")
    parser.add_argument("--throughput-only", type=int, metavar="PAIRS", help="only the "
                        "export against PyAV alone, this many alternating pairs")  # fmt: skip
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="dataset-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("SVT_LOG", "1")
    setup(work)
    long_episode = record_and_convert(work, "bench", args.duration)[0]
    if args.throughput_only:
        (work / "t").mkdir(exist_ok=True)
        report = throughput(long_episode, work / "t", repeats=args.throughput_only)
        print(json.dumps({"throughput": report}, indent=1))
        return
    short_episode = record_and_convert(work, "short", 1.0)[0]
    result = {"throughput": throughput(long_episode, work / "t"),
              "workers": workers(short_episode, work / "w"),
              "sizes": sizes(long_episode, work / "t"),
              "rebuild": rebuild_and_append(short_episode, work, args.episodes)}  # fmt: skip
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
