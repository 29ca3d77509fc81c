"""The lab of docs/processing.md, on loopback, with nothing shared but the services: a rig, two
workers and the deployer each on a data dir of its own, PostgreSQL, a moto S3 server (the
bucket) and `prefect server start` on a PostgreSQL database of its own.

- Deployments without a checkout: `raiden serve --pool` registers module entrypoints; the two
  `prefect worker start --limit 2` workers run them from raiden-platform built as a wheel and
  installed away from the checkout (PYTHONPATH, a working directory of their own).
- Workers that share no disk: `raiden record` on the rig's data dir uploads each raw episode
  after it commits, then sends its event (two episodes are recorded with no Prefect API
  configured: their events are never sent, which is the sweep's work). A worker, whose data
  dir never had the raw episode, fetches it from the bucket, checks it, converts, validates,
  uploads the processed episode and removes its copy. Each episode is processed exactly once
  (its four stage rows carry one flow run); the rig's data dir gets no processed output.
- Concurrency: the test holds both `raiden-episodes` slots until all four episodes wait for
  one (two event runs and the sweep's two subflows, on two workers), then lets go. No stage
  begins while the slots are held; the peak number of episodes in flight, measured from the
  stage rows (first stage begun to last ended, inside the slot), is two. A sweep run
  afterwards finds nothing left, and one SIGTERM to a worker's process group stops it.

The pool is created paused and resumed once both workers poll it and every run is scheduled,
so both workers take runs (the first to poll takes two, its limit, the other the third).
Nothing about latency is asserted.
"""

from __future__ import annotations

import json
import os
import sys
import uuid
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import pytest
from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from flows.limits import EPISODE_LIMIT
from raiden_platform.db import catalog, files, runs
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import FileKind, ProcessingState
from tests.fixtures.database import PostgresServer
from tests.fixtures.s3 import ACCESS_KEY_ID, SECRET_ACCESS_KEY
from tests.flows.lab import LAB_SETTINGS, REPO, Lab, free_port

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client

pytestmark = [pytest.mark.postgres, pytest.mark.slow]

PREFECT = str(Path(sys.executable).with_name("prefect"))
RAIDEN = (sys.executable, "-m", "raiden_platform.cli")
POOL = "raiden-lab"
WORKERS = ("w1", "w2")
EPISODES = 4
SLOTS = 2  # RAIDEN_EPISODE_CONCURRENCY: the lab's raiden-episodes slots
PREFIX = "lab"


def _rig_file(path: Path) -> Path:
    """config/rig.sim.toml with 160x120 cameras: the same rig, less for two cores to record
    and convert while three servers run."""
    import tomllib

    rig = tomllib.loads((REPO / "config" / "rig.sim.toml").read_text())
    for camera in rig["cameras"]:
        camera.update(width=160, height=120, scene="planar")  # no MuJoCo load per camera
    tables = [(f"[{k}]", v) for k, v in rig.items() if isinstance(v, dict)]
    tables += [(f"[[{k}]]", t) for k, v in rig.items() if isinstance(v, list) for t in v]
    lines = [f"{k} = {json.dumps(v)}" for k, v in rig.items() if not isinstance(v, dict | list)]
    for header, table in tables:
        assert isinstance(table, dict), f"{header} is not a table"
        assert not any(isinstance(v, dict) for v in table.values()), f"{header} nests a table"
        lines += [header, *(f"{k} = {json.dumps(v)}" for k, v in table.items())]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def lab(tmp_path: Path, pg_server: PostgresServer, pg_template: str, s3_endpoint: str,
        bucket: str) -> Iterator[Lab]:  # fmt: skip
    """A lab's environment, its raiden database (migrated), the Prefect server's (empty) and a
    bucket, dropped at the end after every process of the lab is stopped. Each machine's own
    data dir is given when its process starts."""
    raiden_db = pg_server.create(template=pg_template)
    prefect_db = pg_server.create()
    root = tmp_path / "lab"
    (root / "prefect-home").mkdir(parents=True)
    (root / "raiden.toml").write_text(LAB_SETTINGS)  # not the checkout's ./raiden.toml, if any
    api_url = f"http://127.0.0.1:{free_port()}/api"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_", "RAIDEN_"))}
    env.update(
        PREFECT_HOME=str(root / "prefect-home"), PREFECT_API_URL=api_url,
        PREFECT_SERVER_ANALYTICS_ENABLED="false", PREFECT_WORKER_QUERY_SECONDS="2",
        RAIDEN_CONFIG_FILE=str(root / "raiden.toml"), RAIDEN_DATA_DIR=str(root / "deployer"),
        RAIDEN_DATABASE_URL=pg_server.url_for(raiden_db),
        RAIDEN_SWEEP_INTERVAL_S="3600",  # no scheduled sweep during the test
        RAIDEN_EPISODE_CONCURRENCY=str(SLOTS),
        RAIDEN_S3_BUCKET=bucket, RAIDEN_S3_ENDPOINT_URL=s3_endpoint, RAIDEN_S3_PREFIX=PREFIX,
        AWS_ACCESS_KEY_ID=ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY=SECRET_ACCESS_KEY,
        AWS_DEFAULT_REGION="us-east-1",
        COLUMNS="160",
    )  # fmt: skip
    server_db_url = make_url(pg_server.url_for(prefect_db)).set(drivername="postgresql+asyncpg")
    lab = Lab(root, env, api_url, server_db_url.render_as_string(False))
    try:
        yield lab
    finally:
        try:
            lab.stop()
        finally:
            pg_server.drop(prefect_db)
            pg_server.drop(raiden_db)


TERMINAL = {"COMPLETED", "FAILED", "CRASHED", "CANCELLED"}
STAGES = ["convert", "align", "validate", "upload"]


def test_a_lab_whose_machines_share_no_disk_processes_each_episode_once(
    lab: Lab, installed_package: Path, s3_client: S3Client, bucket: str
) -> None:
    engine = make_engine(lab.env["RAIDEN_DATABASE_URL"])
    try:
        with lab.reporting():
            _rehearse(lab, make_session_factory(engine), installed_package, s3_client, bucket)
    finally:
        engine.dispose()


def _rehearse(lab: Lab, sessions: sessionmaker[Session], installed: Path, s3_client: S3Client,
              bucket: str) -> None:  # fmt: skip
    with session_scope(sessions) as session:
        catalog.add_task(session, "pick_cube", "pick up the cube")
        catalog.add_teacher(session, "ada")
    port = str(httpx.URL(lab.api_url).port)
    lab.start("server", PREFECT, "server", "start", "--host", "127.0.0.1", "--port", port,
              "--no-ui", PREFECT_SERVER_DATABASE_CONNECTION_URL=lab.server_db_url)  # fmt: skip
    lab.wait_for("the Prefect server to answer", lambda: lab.api("GET", "/health") or None, 120)
    lab.mark("server")
    # Paused until both workers poll and every run is scheduled (see the docstring).
    lab.run("pool", PREFECT, "work-pool", "create", "--type", "process", "--paused", POOL,
            timeout_s=120)  # fmt: skip
    data = {name: lab.root / name / "data" for name in ("rig", *WORKERS)}
    for name in WORKERS:  # a machine with `pip install raiden-platform`, the settings, no checkout
        (lab.root / name).mkdir()
        lab.start(name, PREFECT, "worker", "start", "--pool", POOL, "--name", name, "--limit", "2",
                  cwd=lab.root / name, PYTHONPATH=str(installed),
                  RAIDEN_DATA_DIR=str(data[name]))  # fmt: skip
    served = lab.run("serve", *RAIDEN, "serve", "--pool", POOL, timeout_s=180)
    assert f"deployed process-episode/on-recorded to work pool {POOL!r}" in served
    on_recorded = lab.api("GET", "/deployments/name/process-episode/on-recorded")["id"]
    sweep = lab.api("GET", "/deployments/name/sweep/sweep")["id"]
    limit = lab.api("GET", "/v2/concurrency_limits/raiden-episodes")
    assert limit["limit"] == SLOTS
    lab.mark("pool, deployments")

    # The rig records two episodes while its Prefect API is not configured (their events are
    # never sent: the sweep's work), then two that are announced.
    rig = ("--rig", str(_rig_file(lab.root / "rig.toml")), "--task", "pick_cube", "--teacher",
           "ada", "-d", "1", "--verdict", "success")  # fmt: skip
    offline = lab.run("record-offline", *RAIDEN, "record", *rig, "-n", "2", timeout_s=300,
                      unset=("PREFECT_API_URL",), RAIDEN_DATA_DIR=str(data["rig"]))  # fmt: skip
    online = lab.run("record", *RAIDEN, "record", *rig, "-n", "2", timeout_s=300,
                     RAIDEN_DATA_DIR=str(data["rig"]))  # fmt: skip
    for index, output in enumerate([offline, offline, online, online]):
        assert f"saved pick_cube/{index:04d}: success" in output
    with session_scope(sessions) as session:
        by_index = {e.episode_index: str(e.id) for e in session.scalars(select(Episode))}
    episodes, announced = set(by_index.values()), {by_index[2], by_index[3]}
    assert len(episodes) == EPISODES
    lab.mark("recording, raw uploads")

    def scheduled() -> list[dict[str, Any]] | None:
        found = lab.flow_runs(on_recorded)
        return found if len(found) >= len(announced) else None

    def polling() -> set[str] | None:
        found = lab.api("POST", f"/work_pools/{POOL}/workers/filter", {})
        online = {w["name"] for w in found if w["status"] == "ONLINE"}
        return online if online >= set(WORKERS) else None

    lab.wait_for("a scheduled run per announced episode", scheduled, 60)
    swept = lab.api("POST", f"/deployments/{sweep}/create_flow_run", {})["id"]  # beside them
    lab.wait_for("both workers to poll the pool", polling, 120)
    # The test holds every slot until all four episodes wait for one: two event runs and the
    # sweep's two subflows, four episodes at once wanting the lab's two slots.
    held = lab.api("POST", "/v2/concurrency_limits/increment-with-lease", {
        "names": [EPISODE_LIMIT], "slots": SLOTS, "mode": "concurrency", "lease_duration": 600,
    })["lease_id"]  # fmt: skip
    lab.api("PATCH", f"/work_pools/{POOL}", {"is_paused": False})
    lab.mark("runs scheduled, workers polling")
    waiting = lab.wait_for("every episode to wait for a slot", lambda: _waits(lab, EPISODES), 240)
    with session_scope(sessions) as session:  # none began while every slot was taken
        assert sum(len(runs.runs_of(session, uuid.UUID(e))) for e in episodes) == 0
    lab.api("POST", "/v2/concurrency_limits/decrement-with-lease", {"lease_id": held})
    print(f"{len(waiting)} episodes waited for a slot")

    def finished() -> list[dict[str, Any]] | None:
        found = [*lab.flow_runs(on_recorded), lab.api("GET", f"/flow_runs/{swept}")]
        ended = len(found) > len(announced) and all(r["state_type"] in TERMINAL for r in found)
        return found if ended else None

    done = lab.wait_for("the runs to finish", finished, 480)
    lab.mark("processing")
    for run in sorted(done, key=lambda r: str(r["start_time"])):
        print(run["name"], run["labels"].get("prefect.worker.name"), run["state_name"],
              run["start_time"], run["end_time"], f"{run['total_run_time']:.1f} s")  # fmt: skip
    events, sweep_run = done[:-1], done[-1]
    assert len(events) == len(announced), [r["name"] for r in events]  # one run per event
    assert {r["created_by"]["type"] for r in events} == {"AUTOMATION"}  # by the event trigger
    assert {r["parameters"]["episode_uuid"] for r in events} == announced
    assert all(r["state_type"] == "COMPLETED" for r in done), [(r["name"], r["state_name"])
                                                               for r in done]  # fmt: skip
    per_worker = Counter(r["labels"].get("prefect.worker.name") for r in done)
    assert set(per_worker) == set(WORKERS), per_worker  # 2 and 1: each worker took a share
    assert _summary(lab, sweep_run["id"]) == ["processed 2 episodes: 2 uploaded"]

    _check_each_episode_once(lab, sessions, episodes, data, s3_client, bucket)
    _check_the_slots_held(sessions, episodes)

    # The sweep deployment, run on a worker again, finds nothing left to do.
    again = lab.api("POST", f"/deployments/{sweep}/create_flow_run", {})["id"]

    def sweep_done() -> dict[str, Any] | None:
        found: dict[str, Any] = lab.api("GET", f"/flow_runs/{again}")
        return found if found["state_type"] in TERMINAL else None

    final = lab.wait_for("the sweep run to finish", sweep_done, 180)
    assert final["state_type"] == "COMPLETED", final["state_name"]
    assert final["labels"].get("prefect.worker.name") in WORKERS
    assert _summary(lab, again) == ["processed 0 episodes: none"]
    assert len(lab.flow_runs(on_recorded)) == len(announced)
    lab.mark("sweep")

    lab.stop(*WORKERS)  # one SIGTERM to each worker's process group
    for name in WORKERS:
        assert lab.stopped[name], f"{name} was still running 30 s after SIGTERM"
        assert f"Worker '{name}' stopped!" in lab.log(name)
    lab.stop("server")
    assert lab.stopped["server"], "the server was still running 30 s after SIGTERM"
    lab.mark("stopping")
    print(lab.timings())


def _check_each_episode_once(lab: Lab, sessions: sessionmaker[Session], episodes: set[str],
                             data: dict[str, Path], s3_client: S3Client,
                             bucket: str) -> None:  # fmt: skip
    """Four stage rows, one flow run, raw fetched from the bucket by a worker; every object
    sent once; the rig's data dir has no processed output, the workers' no raw episode."""
    everything: set[str] = set()
    for episode_id in episodes:
        with session_scope(sessions) as session:
            row = session.get(Episode, uuid.UUID(episode_id))
            assert row is not None
            assert row.processing_state is ProcessingState.UPLOADED, row.processing_error
            stages = runs.runs_of(session, row.id)
            keys = {f.s3_key for kind in (FileKind.RAW, FileKind.PROCESSED)
                    for f in files.files_of(session, row.id, kind)}  # fmt: skip
            assert [(r.stage, r.outcome) for r in stages] == [(s, "completed") for s in STAGES]
            assert len({r.flow_run_id for r in stages}) == 1  # one run, once
            convert, upload = stages[0].parameters, stages[-1].parameters
            raw_path = row.raw_path
        assert convert["raw"] == "fetched" and convert["raw_manifest"] == (
            f"s3://{bucket}/{PREFIX}/sim/pick_cube/{episode_id}/raw/manifest.json"
        ), convert
        stored = _keys_under(s3_client, bucket, f"{PREFIX}/sim/pick_cube/{episode_id}/")
        assert stored == keys | set(upload["manifests"].values())
        # The rig sent the raw objects; the worker only what the rig could not have.
        raw_keys = {k for k in stored if "/raw/" in k}
        processed_keys = stored - raw_keys
        assert (upload["sent"], upload["skipped"]) == (len(processed_keys), len(raw_keys))
        everything |= stored
        assert (data["rig"] / raw_path / "manifest.json").is_file()
        for name in WORKERS:
            assert not (data[name] / raw_path).exists()  # never the rig's files, here
    assert _keys_under(s3_client, bucket, f"{PREFIX}/") == everything  # and nothing else
    assert not (data["rig"] / "processed").exists()
    converted = sorted(p.name for name in WORKERS
                       for p in (data[name] / "processed" / "pick_cube").glob("*"))  # fmt: skip
    assert len(converted) == EPISODES
    for name in WORKERS:
        scratch = data[name] / "scratch"
        assert not scratch.exists() or not any(scratch.iterdir()), name  # copies removed


def _keys_under(s3_client: S3Client, bucket: str, prefix: str) -> set[str]:
    pages = s3_client.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix)
    return {item["Key"] for page in pages for item in page.get("Contents", [])}


def _check_the_slots_held(sessions: sessionmaker[Session], episodes: set[str]) -> None:
    """Episodes in flight at once, each from its first stage's start to its last stage's end
    (inside its raiden-episodes slot): at most SLOTS."""
    spans = []
    with session_scope(sessions) as session:
        for episode_id in episodes:
            stages = runs.runs_of(session, uuid.UUID(episode_id))
            ends = [r.finished_at for r in stages]
            assert all(ends), "a stage row without an end"
            spans.append((min(r.started_at for r in stages), max(e for e in ends if e)))
    moments = sorted(
        [(start, 1) for start, _ in spans] + [(end, -1) for _, end in spans],
        key=lambda m: (m[0], m[1]),
    )  # an end before a start at the same instant
    in_flight = peak = 0
    for _, step in moments:
        in_flight += step
        peak = max(peak, in_flight)
    print(f"peak episodes in flight: {peak} (slots: {SLOTS})")
    assert peak == SLOTS  # never more, and the slots were used


def _messages(lab: Lab, flow_names: list[str]) -> list[str]:
    """Every log line of the lab's runs of these flows (subflows included)."""
    body = {"flows": {"name": {"any_": flow_names}}, "limit": 50}
    run_ids = [r["id"] for r in lab.api("POST", "/flow_runs/filter", body)]
    messages: list[str] = []
    while True:
        body = {"logs": {"flow_run_id": {"any_": run_ids}}, "limit": 200, "offset": len(messages)}
        page = lab.api("POST", "/logs/filter", body)
        if not page:
            return messages
        messages += [m["message"] for m in page]


def _waits(lab: Lab, expected: int) -> list[str] | None:
    """The episodes whose run said it waits for a slot, once `expected` have."""
    lines = [m for m in _messages(lab, ["process-episode"]) if "waits for a free slot" in m]
    return lines if len({line.split()[0] for line in lines}) >= expected else None


def _summary(lab: Lab, flow_run_id: str) -> list[str]:
    def found() -> list[str] | None:
        body = {"logs": {"flow_run_id": {"any_": [flow_run_id]}}, "limit": 200}
        messages = [m["message"] for m in lab.api("POST", "/logs/filter", body)]
        return [m for m in messages if m.startswith("processed ")] or None

    return lab.wait_for("the sweep's summary in its logs", found, 30)
