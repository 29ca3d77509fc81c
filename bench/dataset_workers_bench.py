"""Dataset benchmark, the two-worker target: one release built by `build-dataset` with its
episodes exported by one real Prefect worker against two, on loopback.

The lab (all on this machine, nothing faked): `prefect server start` on a SQLite database of
its own; a process work pool; `export-episode` deployed to it with its module entrypoint (as
`raiden serve --pool` deploys it); `prefect worker start --pool ... --limit 1` workers, each
pinned to a core of its own with `taskset` (one worker = one machine's share; the flow-run
processes it spawns inherit the pin); `build-dataset` served by a `serve` process (not
pinned), so the build runs from a deployment and starts one `export-episode` flow run per
episode on the pool (flows/build_dataset_export.py), then writes, verifies, uploads to the
local object store and publishes the release.

Episodes: one recorded on the simulated rig (three 640x480 cameras with depth, 30 fps) and
converted, then cloned `--episodes` times as uploaded episodes of their own (UUIDs, conversion
keys), so every build encodes every episode. Each build is a new dataset over the same
episodes whose export keys differ (a depth range for a camera that does not exist), so no
part is reused and every episode's frames are checked against its PNGs each time (by its
own export run since exports verify themselves; by the build's verify task before). The
order of one and two workers alternates each round.

Per build: wall time from `run_deployment` to the published release; the export phase (first
export run's start to the last one's end, from the API) and the rest of the wall time (the
serial part: starting, writing, verifying, uploading); the run time of each of the build
run's own tasks (plan, write, verify, upload); the sum of the export runs' own run
times (Prefect's `total_run_time`); the CPU seconds of each worker's flow-run processes and of
the build's own run (as reaped by the worker and the `serve` process: /proc stat cutime and
cstime); the 1-minute load average before and after.

    python bench/dataset_workers_bench.py --duration 2 --episodes 4 --rounds 1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.conversion_bench import _raiden  # noqa: E402
from bench.dataset_bench import bench_env, clone, record_and_convert, setup  # noqa: E402
from tests.flows.lab import LAB_SETTINGS, Lab, free_port  # noqa: E402

PREFECT = str(Path(sys.executable).with_name("prefect"))
POOL = "dataset-bench"
CORES = (0, 1)

DEPLOY_EXPORT = f"""
from prefect.types.entrypoint import EntrypointType
from flows.build_dataset_export import export_episode_flow
export_episode_flow.deploy(name="export-episode", work_pool_name={POOL!r},
    entrypoint_type=EntrypointType.MODULE_PATH, build=False, push=False,
    print_next_steps=False, ignore_warnings=True)
"""
SERVE_BUILD = """
from prefect import serve
from flows.build_dataset import build_dataset
serve(build_dataset.to_deployment(name="build-dataset"), limit=1, query_seconds=1)
"""
RUN_BUILD = """
import json, sys, time
from pathlib import Path
from prefect.deployments import run_deployment
started = time.monotonic()
run = run_deployment("build-dataset/build-dataset", parameters={"name": sys.argv[1]},
                     timeout=3600, as_subflow=False)
Path(sys.argv[2]).write_text(json.dumps({"id": str(run.id), "wall_s": time.monotonic() - started,
                                         "state": run.state.type.value if run.state else None}))
"""


def lab_env(work: Path, api_url: str) -> dict[str, str]:
    return {
        **bench_env(work),
        "PREFECT_API_URL": api_url,
        "PREFECT_HOME": str(work / "prefect-home"),
        "PREFECT_API_DATABASE_CONNECTION_URL": f"sqlite+aiosqlite:///{work / 'prefect.db'}",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "PREFECT_WORKER_QUERY_SECONDS": "1",
        "PREFECT_WORKER_PREFETCH_SECONDS": "1",
        "PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW": "ignore",
        "DO_NOT_TRACK": "1",
    }


def start_lab(work: Path) -> Lab:
    port = str(free_port())
    url = f"http://127.0.0.1:{port}/api"
    lab = Lab(work / "logs", lab_env(work, url), url, "")
    lab.root.mkdir(parents=True, exist_ok=True)
    lab.start("server", PREFECT, "server", "start", "--host", "127.0.0.1", "--port", port)
    lab.wait_for("the Prefect API", lambda: lab.api("GET", "/health") or None, 300)
    lab.run("pool", PREFECT, "work-pool", "create", "--type", "process", POOL, timeout_s=120)
    lab.run("deploy", sys.executable, "-c", DEPLOY_EXPORT, timeout_s=300)
    lab.start("controller", sys.executable, "-c", SERVE_BUILD)
    return lab


def start_workers(lab: Lab, count: int) -> list[str]:
    names = [f"w{core}" for core in CORES[:count]]
    for name, core in zip(names, CORES, strict=False):
        lab.start(name, "/usr/bin/taskset", "-c", str(core), PREFECT, "worker", "start",
                  "--pool", POOL, "--name", name, "--limit", "1")  # fmt: skip

    def polling() -> bool | None:
        found = lab.api("POST", f"/work_pools/{POOL}/workers/filter", {})
        online = {w["name"] for w in found if w.get("status") == "ONLINE"}
        return True if set(names) <= online else None

    lab.wait_for(f"{count} worker(s) polling", polling, 300)
    return names


def export_runs(lab: Lab, build_id: str) -> list[dict[str, Any]]:
    body = {"flow_runs": {"parent_flow_run_id": {"any_": [build_id]}}, "limit": 200}
    runs: list[dict[str, Any]] = lab.api("POST", "/flow_runs/filter", body)
    return [r for r in runs if r["name"].startswith("export-")]


def build_tasks(lab: Lab, build_id: str) -> dict[str, float]:
    """Run time (s) of the build run's own tasks (plan, write, verify, upload): the serial
    part, by Prefect's `total_run_time`. The placeholders of its export subflow runs are
    left out (they wait for the exports)."""
    body = {"flow_runs": {"id": {"any_": [build_id]}}, "limit": 200}
    tasks: list[dict[str, Any]] = lab.api("POST", "/task_runs/filter", body)
    own = ("plan-", "write-", "verify-", "upload-")
    return {t["name"].split("-")[0]: round(float(t["total_run_time"]), 2)
            for t in tasks if t["name"].startswith(own)}  # fmt: skip


def _seconds(stamp: str) -> float:
    from datetime import datetime

    return datetime.fromisoformat(stamp).timestamp()


def reaped_cpu_s(pid: int) -> float:
    """CPU seconds of the children `pid` has waited for (a worker's flow-run processes)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[13]) + int(fields[14])) / os.sysconf("SC_CLK_TCK")


def build(lab: Lab, work: Path, workers: int, name: str) -> dict[str, Any]:
    env = bench_env(work)
    # A depth range for a camera that does not exist changes nothing in the work but the
    # export keys: no part of an earlier build is reused, and no export is trusted for
    # having passed before (every episode's frames are decoded and compared each time).
    _raiden(env, "dataset", "create", name, "--task", "short", "--depth-max", f"none-{name}=4.0")
    names = start_workers(lab, workers)
    load_before = os.getloadavg()[0]
    controller = reaped_cpu_s(lab.processes["controller"].pid)
    result = work / f"build-{name}.json"
    lab.run(f"build-{name}", sys.executable, "-c", RUN_BUILD, name, str(result), timeout_s=3600)
    load_after = os.getloadavg()[0]
    said = json.loads(result.read_text())
    cpu = {w: round(reaped_cpu_s(lab.processes[w].pid), 1) for w in names}
    controller = reaped_cpu_s(lab.processes["controller"].pid) - controller
    lab.stop(*names)
    lab.services.difference_update(names)  # stopped on purpose: not a failure of the lab
    logs = {worker: lab.log(worker) for worker in names}
    if said["state"] != "COMPLETED":
        raise SystemExit(f"{name}: the build ended {said['state']}; see {lab.root}")
    runs = export_runs(lab, said["id"])
    starts = [_seconds(r["start_time"]) for r in runs if r.get("start_time")]
    ends = [_seconds(r["end_time"]) for r in runs if r.get("end_time")]
    # A flow-run process logs to its worker's output; every worker may try to submit a run.
    taken = {w: sum(f"Beginning subflow run '{r['name']}'" in text for r in runs)
             for w, text in logs.items()}  # fmt: skip
    return {
        "workers": workers,
        "dataset": name,
        "build_wall_s": round(said["wall_s"], 1),
        "export_phase_s": round(max(ends) - min(starts), 1),
        "serial_s": round(said["wall_s"] - (max(ends) - min(starts)), 1),
        "build_tasks_s": build_tasks(lab, said["id"]),
        "export_runs": len(runs),
        "export_run_time_sum_s": round(sum(float(r["total_run_time"]) for r in runs), 1),
        "export_runs_by_worker": taken,
        "export_cpu_s_by_worker": cpu,
        "build_run_cpu_s": round(controller, 1),
        "load_1min_before": round(load_before, 2),
        "load_1min_after": round(load_after, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0, help="the episode, s")
    parser.add_argument("--episodes", type=int, default=4, help="episodes in the release")
    parser.add_argument("--rounds", type=int, default=1, help="one-then-two pairs, alternating")
    parser.add_argument("--work", type=Path, help="keep everything here")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="dataset-workers-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    # A loaded machine stalls the simulated recorder; this bench is about the export.
    (work / "raiden.toml").write_text(LAB_SETTINGS)
    setup(work)
    source = record_and_convert(work, "bench", args.duration)[0]
    for index in range(1, args.episodes + 1):
        clone(source, work / "data" / "processed" / "short" / f"{index + 1000:04d}", work)
    lab = start_lab(work)
    results = []
    try:
        with lab.reporting():
            for round_ in range(args.rounds):
                order = (1, 2) if round_ % 2 == 0 else (2, 1)
                for workers in order:
                    results.append(build(lab, work, workers, f"r{round_}w{workers}"))
                    print(json.dumps(results[-1]), file=sys.stderr)
    finally:
        lab.stop()
    one = [r for r in results if r["workers"] == 1]
    two = [r for r in results if r["workers"] == 2]
    summary = {
        "episodes": args.episodes,
        "cpu_count": os.cpu_count(),
        "builds": results,
        "speedup_build": [round(a["build_wall_s"] / b["build_wall_s"], 2)
                          for a, b in zip(one, two, strict=True)],
        "speedup_export_phase": [round(a["export_phase_s"] / b["export_phase_s"], 2)
                                 for a, b in zip(one, two, strict=True)],
        "load_1min_end": round(os.getloadavg()[0], 2),
    }  # fmt: skip
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
