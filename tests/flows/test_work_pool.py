"""The lab of docs/processing.md, on loopback: `prefect server start` on a PostgreSQL
database of its own, a process work pool, the deployments registered by `raiden serve --pool`, two
`prefect worker start --limit 2` workers, and `raiden record` on the simulated rig, whose
`raiden.episode.recorded` events each become one run. Every episode is converted and uploaded
once, the runs are spread over both workers, a sweep run afterwards finds nothing left, and
one SIGTERM to a worker's process group stops it.

The spread is asserted only as far as it does not depend on timing: the pool is created paused
and resumed once both workers poll it and every event has become a scheduled run, so the
first worker to poll takes two runs (its limit) and the other the third. (The first could take
the third only if one of its runs ended before the other's next poll, 2 s later; a run takes
longer than that to start.) Nothing about latency is asserted.
"""

from __future__ import annotations

import json
import os
import sys
import uuid
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import select
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import catalog, files, runs
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.storage import LocalObjectStore
from raiden_platform.storage.configured import LOCAL_STORE_DIR
from tests.fixtures.database import PostgresServer
from tests.flows.lab import REPO, Lab, free_port

pytestmark = [pytest.mark.postgres, pytest.mark.slow]

PREFECT = str(Path(sys.executable).with_name("prefect"))
RAIDEN = (sys.executable, "-m", "raiden_platform.cli")
POOL = "raiden-lab"
WORKERS = ("w1", "w2")
EPISODES = 3

#: The lab's raiden.toml. The simulated rig's recorder can stall on a loaded machine (a joint
#: gap, a dropped frame, a slow loop); how such a recording is judged is tested elsewhere, so
#: here those checks warn instead of failing the episode.
LAB_SETTINGS = """\
[validation]
max_robot_gap_ms = 1000.0

[validation.severity]
dropped_frames = "warning"
sync_error_p99_ms = "warning"
sync_error_max_ms = "warning"
robot_rate_hz = "warning"
joint_coverage = "warning"
"""


def _rig_file(path: Path) -> Path:
    """config/rig.sim.toml with 160x120 cameras: the same rig, less for two cores to record
    and convert while three servers run."""
    import tomllib

    rig = tomllib.loads((REPO / "config" / "rig.sim.toml").read_text())
    for camera in rig["cameras"]:
        camera.update(width=160, height=120)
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
def lab(tmp_path: Path, pg_server: PostgresServer, pg_template: str) -> Iterator[Lab]:
    """A lab's environment, its raiden database (migrated) and the Prefect server's (empty),
    dropped at the end after every process of the lab is stopped."""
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
        RAIDEN_CONFIG_FILE=str(root / "raiden.toml"), RAIDEN_DATA_DIR=str(root / "data"),
        RAIDEN_DATABASE_URL=pg_server.url_for(raiden_db),
        RAIDEN_SWEEP_INTERVAL_S="3600",  # no scheduled sweep during the test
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


def test_two_workers_on_a_pool_process_each_recorded_episode_once(lab: Lab) -> None:
    engine = make_engine(lab.env["RAIDEN_DATABASE_URL"])
    try:
        with lab.reporting():
            _rehearse(lab, make_session_factory(engine))
    finally:
        engine.dispose()


def _rehearse(lab: Lab, sessions: sessionmaker[Session]) -> None:
    with session_scope(sessions) as session:
        catalog.add_task(session, "pick_cube", "pick up the cube")
        catalog.add_teacher(session, "ada")
    port = str(httpx.URL(lab.api_url).port)
    lab.start("server", PREFECT, "server", "start", "--host", "127.0.0.1", "--port", port,
              "--no-ui", PREFECT_SERVER_DATABASE_CONNECTION_URL=lab.server_db_url)  # fmt: skip
    lab.wait_for("the Prefect server to answer", lambda: lab.api("GET", "/health") or None, 120)
    lab.mark("server")
    # Paused until both workers poll and every event is a scheduled run (see the docstring).
    lab.run("pool", PREFECT, "work-pool", "create", "--type", "process", "--paused", POOL,
            timeout_s=120)  # fmt: skip
    for name in WORKERS:
        lab.start(name, PREFECT, "worker", "start", "--pool", POOL, "--name", name, "--limit", "2")
    served = lab.run("serve", *RAIDEN, "serve", "--pool", POOL, timeout_s=180)
    assert f"deployed process-episode/on-recorded to work pool {POOL!r}" in served
    on_recorded = lab.api("GET", "/deployments/name/process-episode/on-recorded")["id"]
    sweep = lab.api("GET", "/deployments/name/sweep/sweep")["id"]
    lab.mark("pool, deployments")

    recorded = lab.run(
        "record", *RAIDEN, "record", "--rig", str(_rig_file(lab.root / "rig.toml")),
        "--task", "pick_cube", "--teacher", "ada", "-n", str(EPISODES), "-d", "2",
        "--verdict", "success", timeout_s=240,
    )  # fmt: skip
    for index in range(EPISODES):
        assert f"saved pick_cube/{index:04d}: success" in recorded
    with session_scope(sessions) as session:
        episodes = {str(e.id) for e in session.scalars(select(Episode))}
    assert len(episodes) == EPISODES
    lab.mark("recording")

    def scheduled() -> list[dict[str, Any]] | None:
        found = lab.flow_runs(on_recorded)
        return found if len(found) >= EPISODES else None

    def polling() -> set[str] | None:
        found = lab.api("POST", f"/work_pools/{POOL}/workers/filter", {})
        online = {w["name"] for w in found if w["status"] == "ONLINE"}
        return online if online >= set(WORKERS) else None

    lab.wait_for("a scheduled run per recorded event", scheduled, 60)
    lab.wait_for("both workers to poll the pool", polling, 120)
    lab.api("PATCH", f"/work_pools/{POOL}", {"is_paused": False})
    lab.mark("runs scheduled, workers polling")

    def finished() -> list[dict[str, Any]] | None:
        found = lab.flow_runs(on_recorded)
        ended = len(found) >= EPISODES and all(r["state_type"] in TERMINAL for r in found)
        return found if ended else None

    done = lab.wait_for("the runs to finish", finished, 300)
    lab.mark("processing")
    for run in sorted(done, key=lambda r: str(r["start_time"])):
        print(run["name"], run["labels"].get("prefect.worker.name"), run["state_name"],
              run["start_time"], run["end_time"], f"{run['total_run_time']:.1f} s")  # fmt: skip
    assert len(done) == EPISODES, [r["name"] for r in done]  # one run per event, no more
    assert {r["created_by"]["type"] for r in done} == {"AUTOMATION"}  # by the event trigger
    assert all(r["state_type"] == "COMPLETED" for r in done), [(r["name"], r["state_name"])
                                                               for r in done]  # fmt: skip
    run_of = {r["parameters"]["episode_uuid"]: r for r in done}
    assert set(run_of) == episodes
    per_worker = Counter(r["labels"].get("prefect.worker.name") for r in done)
    assert set(per_worker) == set(WORKERS), per_worker  # 2 and 1: each worker took a share

    store = LocalObjectStore(Path(lab.env["RAIDEN_DATA_DIR"]) / LOCAL_STORE_DIR)
    everything: set[str] = set()
    for episode_id, run in run_of.items():
        with session_scope(sessions) as session:
            row = session.get(Episode, uuid.UUID(episode_id))
            assert row is not None
            assert row.processing_state is ProcessingState.UPLOADED, row.processing_error
            stages = runs.runs_of(session, row.id)
            keys = {f.s3_key for kind in (FileKind.RAW, FileKind.PROCESSED)
                    for f in files.files_of(session, row.id, kind)}  # fmt: skip
            assert [(r.stage, r.outcome) for r in stages] == [(s, "completed") for s in STAGES]
            assert {r.flow_run_id for r in stages} == {run["id"]}  # that one run, once
            upload = stages[-1].parameters
        stored = {info.key for info in store.list(f"raiden/sim/pick_cube/{episode_id}/")}
        assert stored == keys | set(upload["manifests"].values())
        assert (upload["sent"], upload["skipped"]) == (len(stored), 0)  # each object sent once
        everything |= stored
    assert {info.key for info in store.list("raiden/")} == everything  # and nothing else

    # The sweep deployment, run on a worker from the checkout, finds nothing left to do.
    swept = lab.api("POST", f"/deployments/{sweep}/create_flow_run", {})["id"]

    def sweep_done() -> dict[str, Any] | None:
        found: dict[str, Any] = lab.api("GET", f"/flow_runs/{swept}")
        return found if found["state_type"] in TERMINAL else None

    def summary() -> list[str] | None:
        body = {"logs": {"flow_run_id": {"any_": [swept]}}, "limit": 200}
        found = [m["message"] for m in lab.api("POST", "/logs/filter", body)]
        return [m for m in found if m.startswith("processed ")] or None

    final = lab.wait_for("the sweep run to finish", sweep_done, 180)
    assert final["state_type"] == "COMPLETED", final["state_name"]
    assert final["labels"].get("prefect.worker.name") in WORKERS
    assert lab.wait_for("the sweep's summary in its logs", summary, 30) == [
        "processed 0 episodes: none"
    ]
    assert len(lab.flow_runs(on_recorded)) == EPISODES
    lab.mark("sweep")
    with session_scope(sessions) as session:
        assert sum(len(runs.runs_of(session, uuid.UUID(e))) for e in episodes) == 4 * EPISODES

    lab.stop(*WORKERS)  # one SIGTERM to each worker's process group
    for name in WORKERS:
        assert lab.stopped[name], f"{name} was still running 30 s after SIGTERM"
        assert f"Worker '{name}' stopped!" in lab.log(name)
    lab.stop("server")
    assert lab.stopped["server"], "the server was still running 30 s after SIGTERM"
    lab.mark("stopping")
    print(lab.timings())
